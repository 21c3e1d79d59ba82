"""What the sculpt step hands the artist: draft OBJs, a README, weights and a sculpt sheet.

Sculpt request folder (:func:`write_sculpt_request`): ``README.md``, ``contact_sheet.png``
and ``sculpt_sheet.png`` (copied, if given), ``keyshape_KK.obj`` (one draft per key-shape,
the rest mesh's faces, quads kept; an OBJ rest mesh is copied line by line with new ``v``
lines, so UVs and groups survive; :func:`write_obj`), ``weights.tsv`` (arkit: one row per
key-shape, column ``keyshape`` then one column per blendshape name) and
``character_sculpts.yaml`` (a ``sculpts:`` block to paste into the character YAML, see
:mod:`lipsync.characters`). :func:`sculpt_sheet` draws each key-shape's mouth beside its
sculpt.
"""

import shutil
from pathlib import Path

import numpy as np


def _obj_text(V, counts, indices, template=None):
    """OBJ text with vertices V; from a template OBJ (its v lines replaced) or plain faces."""
    vlines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in V]
    if template is not None and Path(template).suffix.lower() == ".obj":
        out, i = [], 0
        for line in Path(template).read_text(encoding="utf-8", errors="replace").splitlines():
            if line.startswith("v "):
                out.append(vlines[i])
                i += 1
            elif line.startswith("vn "):
                continue  # stale after sculpting; DCC tools recompute them
            elif line.startswith("f "):
                out.append("f " + " ".join(_strip_normal(tok) for tok in line.split()[1:]))
            else:
                out.append(line)
        if i == len(V):
            return "\n".join(out) + "\n"
    offsets = np.r_[0, np.cumsum(counts)]
    flines = ["f " + " ".join(str(int(v) + 1) for v in indices[offsets[f]:offsets[f + 1]])
              for f in range(len(counts))]
    return "\n".join(vlines + flines) + "\n"


def _strip_normal(token):
    parts = token.split("/")
    return "/".join(parts[:2]).rstrip("/") if len(parts) == 3 else token


def write_obj(path, V, character):
    """Write vertices ``V`` (n, 3) with the character's original polygons as OBJ, atomically."""
    from lipsync.atomic import write_text

    write_text(path, _obj_text(V, character.face_vertex_counts, character.face_vertex_indices,
                               character.rest_mesh_path))


_README = """# Sculpt request: {name}

{K} key-shapes were identified in the training video. For each one, `keyshape_KK.obj` is a
draft of the character making that mouth shape ({method}). `contact_sheet.png` shows the
actor's mouth at each key-shape; `sculpt_sheet.png` (if present) shows draft beside mouth.

To refine:

1. Open `keyshape_KK.obj` in your DCC tool (Blender, Maya, ZBrush, ...), e.g. as a shape key
   or blendshape target of the rest mesh, and sculpt it to match key-shape KK of the
   contact sheet. Key-shape {neutral:02d} is the neutral (most closed) mouth.
2. **Keep the topology and the vertex order**: move vertices only, never add, delete, merge or
   reorder them (in Blender, import/export with "Keep Vertex Order"; export without
   triangulating). Files with a different vertex count or faces are rejected.
3. Save the refined files, e.g. in a folder `refined/` beside `character.yaml`, and point the
   character YAML at them (paths relative to the YAML), see `character_sculpts.yaml`:

   ```yaml
   sculpts:
     3: refined/keyshape_03.obj     # only the ones you refined; the rest stay drafted
   ```

   or `sculpts: refined/keyshape_{{index:02d}}.obj` when every key-shape is refined.
4. Re-run the workflow: the refined sculpts replace the drafts.
{weights}
Re-identifying key-shapes (new training video or settings) renumbers them: refine again.
"""


def write_sculpt_request(folder, character, keyshapes, drafts, weights=None, names=(),
                         contact_sheet_png=None, sculpt_sheet_png=None):
    """Write the sculpt request folder for the artist (module docstring).

    Parameters
    ----------
    folder : str or Path
    character : Character
    keyshapes : KeyShapes
    drafts : (K, n, 3) float
    weights : (K, B) float, optional
    names : sequence of str
        Blendshape names of the weight columns.
    contact_sheet_png : str or Path, optional
        Copied as ``contact_sheet.png``.
    sculpt_sheet_png : str or Path, optional
        Copied as ``sculpt_sheet.png`` (:func:`sculpt_sheet` of the drafts).

    Returns
    -------
    Path
        The folder.
    """
    from lipsync.atomic import atomic_path, write_text

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    K = len(drafts)
    for k in range(K):
        write_obj(folder / f"keyshape_{k:02d}.obj", drafts[k], character)
    weights_note = ""
    if weights is not None:
        rows = ["\t".join(["keyshape", *names])]
        rows += ["\t".join([str(k), *(f"{w:.4f}" for w in weights[k])]) for k in range(K)]
        write_text(folder / "weights.tsv", "\n".join(rows) + "\n")
        weights_note = ("\n`weights.tsv` holds the blendshape weights of each draft (row = "
                        "key-shape): a starting point if you prefer to dial the rig.\n")
    for name, src in (("contact_sheet.png", contact_sheet_png),
                      ("sculpt_sheet.png", sculpt_sheet_png)):
        if src is not None:
            with atomic_path(folder / name) as tmp:
                shutil.copyfile(src, tmp)
    method = (character.drafting or {}).get("method", "given")
    method = {"arkit": "ARKit blendshape weights matched to the actor's mouth landmarks",
              "performer": "the actor's tracked face"}.get(method, method)
    write_text(folder / "README.md", _README.format(
        name=character.name, K=K, method=method, neutral=int(keyshapes.neutral_index_),
        weights=weights_note))
    write_text(folder / "character_sculpts.yaml", "sculpts:\n" + "".join(
        f"  {k}: refined/keyshape_{k:02d}.obj\n" for k in range(K)))
    return folder


def sculpt_sheet(path, keyshapes, sculpts, faces, renderer_factory=None, vertex_ids=None,
                 columns=4, cell=(192, 256)):
    """PNG of every key-shape's mouth crop beside a front render of its sculpt.

    Parameters
    ----------
    path : str or Path
        Output PNG.
    keyshapes : KeyShapes
        ``mouth_crop_`` (K, 48, 96) uint8.
    sculpts : (K, n, 3) float
    faces : (m, 3) int
    renderer_factory : callable, optional
        ``renderer_factory(faces, width, height)`` -> object with ``fit(points, vertex_ids)``
        and ``render(points)``; default :class:`lipsync.render.MeshRenderer` (front view).
    vertex_ids : (c,) int, optional
        Vertices to frame (e.g. the controls: lips and jaw); default all.
    columns : int
        Key-shapes per row.
    cell : (int, int)
        (height, width) of each image in pixels.
    """
    import cv2

    from lipsync.atomic import atomic_path

    if renderer_factory is None:
        from lipsync.render import MeshRenderer

        renderer_factory = lambda f, w, h: MeshRenderer(f, w, h, view="front")  # noqa: E731
    H, W = cell
    K = len(sculpts)
    renderer = renderer_factory(np.asarray(faces), W, H)
    renderer.fit(np.asarray(sculpts), vertex_ids)
    label_h = 22
    rows = int(np.ceil(K / columns))
    sheet = np.full((rows * (H + label_h), columns * 2 * W, 3), 255, dtype=np.uint8)
    for k in range(K):
        r, c = divmod(k, columns)
        y0, x0 = r * (H + label_h), c * 2 * W
        crop = cv2.resize(np.asarray(keyshapes.mouth_crop_[k]), (W, W // 2),
                          interpolation=cv2.INTER_LINEAR)
        tile = np.full((H, W), 0, dtype=np.uint8)
        top = (H - crop.shape[0]) // 2
        tile[top:top + crop.shape[0]] = crop
        sheet[y0 + label_h:y0 + label_h + H, x0:x0 + W] = tile[..., None]
        sheet[y0 + label_h:y0 + label_h + H, x0 + W:x0 + 2 * W] = renderer.render(sculpts[k])
        label = f"{k:02d}" + (" neutral" if k == int(keyshapes.neutral_index_) else "")
        cv2.putText(sheet, label, (x0 + 4, y0 + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1,
                    cv2.LINE_AA)
    if hasattr(renderer, "release"):
        renderer.release()
    ok, buf = cv2.imencode(".png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.tobytes())
    return Path(path)
