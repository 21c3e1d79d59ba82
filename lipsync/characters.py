"""Characters: rest mesh, anchor and control vertices, and one sculpt per key-shape.

A character is a folder with a ``character.yaml`` validated by
``lipsync/data/character.schema.yaml``. Paths in it are relative to the YAML's folder;
``${LIPSYNC_DATA}`` in a path is the ``LIPSYNC_DATA`` environment variable or, when unset,
the ``data_root`` key (itself relative to the YAML). Example (``characters/ict_facekit``)::

    name: ict_facekit
    data_root: ../../../shared/data          # ../shared beside the repository
    rest_mesh: ${LIPSYNC_DATA}/ict_facekit/FaceXModel/generic_neutral_mesh.obj
    meters_per_unit: 0.01
    index_file: ${LIPSYNC_DATA}/ict_facekit/FaceXModel/vertex_indices.json
    landmarks: {key: idx_to_landmark_verts}  # 68 iBUG vertex ids
    anchors: {key: idx_to_rigid_verts}       # held at rest
    controls: {ibug68: [4, 5, ..., 12, 48, ..., 67]}
    drafting: {method: arkit, folder: ${LIPSYNC_DATA}/ict_facekit/FaceXModel,
               names: [jawOpen, mouthClose, ...]}
    sculpts: {3: refined/keyshape_03.obj}    # optional artist-made sculpts

Vertex sets (``landmarks``, ``anchors``, ``controls``) are a list of vertex ids, a named list
in ``index_file`` (``{key: NAME}``) or iBUG-68 points through ``landmarks``
(``{ibug68: [...]}``). Connected components with neither anchors nor controls (ICT: teeth,
gums, tongue, eyes) are left to :class:`lipsync.meshik.MeshIK`'s ``auto_anchor``, which pins
one vertex of each at the linear blend of the sculpts (so the lower teeth follow the jaw).

Sculpts (``sculpts:``) are a list (entry i for key-shape i, exactly one per key-shape), a
mapping key-shape index -> file, or a template with ``{index}``. Each is checked against the
rest mesh: same vertex count and faces, finite, no degenerate triangles. Key-shapes without a
refined sculpt are drafted when ``drafting`` is set, otherwise they are an error.

Drafting methods
----------------
``performer`` (also the built-in character ``"performer"``, no YAML needed): the actor's own
face. Topology: the 852 triangles of mediapipe's ``FACEMESH_TESSELATION`` on landmarks
0..467 (the 3-cycles of its edge graph minus the two that enclose a valence-3 vertex; the
edge set holds no more faces, so the 898 of mediapipe's canonical model cannot be recovered
from it; the iris points 468..477 are not in the tessellation and are dropped). Rest = the
canonical landmarks of the neutral key-shape, sculpt k = those of key-shape k, both turned
by :data:`PERFORMER_AXES` from the tracking's canonical frame (+y down, +z away from the
camera) into +Y up, looking down +Z. Optional midpoint subdivision: a fixed sparse linear map
from the 468 landmarks to the vertices, applied to every sculpt (the 468 original vertices
keep their ids and positions). Anchors: ``lipsync.landmarks.STABLE``; controls:
``lipsync.landmarks.MOUTH_AND_JAW``. Units: canonical cm (``meters_per_unit`` 0.01).

``arkit``: a character with ARKit-style blendshapes of its own topology. Each key-shape is
first moved onto the neutral key-shape's skull (similarity on ``lipsync.landmarks.STABLE``:
clips tracked with different templates sit in slightly different canonical frames). The
displacement of its iBUG-68 ``fit_points`` (default mouth 48-67 and lower jaw 4-12, through
``lipsync.landmarks.MEDIAPIPE_TO_IBUG68``) from the neutral key-shape is then carried into
the character's frame by the similarity (Umeyama: rotation, which includes the
:data:`PERFORMER_AXES` flip, and the face-size ratio) that maps the neutral key-shape's iBUG
nose and eye-corner points (27-35, 36, 39, 42, 45) onto the character's, and matched by
weights in [0, 1] (``scipy.optimize.lsq_linear``, bounded, with a ridge of ``ridge`` times
the mean squared column norm); the draft is ``rest + sum_b w_b (shape_b - rest)``.

Sculpt request folder (:func:`write_sculpt_request`): ``README.md``, ``contact_sheet.png``
and ``sculpt_sheet.png`` (copied, if given), ``keyshape_KK.obj`` (one draft per key-shape,
the rest mesh's faces, quads kept; an OBJ rest mesh is copied line by line with new ``v``
lines, so UVs and groups survive), ``weights.tsv`` (arkit: one row per key-shape, column
``keyshape`` then one column per blendshape name) and ``character_sculpts.yaml`` (a
``sculpts:`` block to paste).

Sculpts file (:func:`save_sculpts` / :func:`load_sculpts`, NPZ): ``sculpts`` (K, n, 3) float,
``faces`` (m, 3) int, ``rest`` (n, 3) float, ``face_vertex_counts`` (p,) int and
``face_vertex_indices`` (sum of counts,) int (the original polygons, for export), ``name`` () str, ``landmarks`` (68,) int (iBUG-68
vertex ids, empty if unknown), ``anchors`` (a,) int, ``controls`` (c,) int, ``refined`` (K,) bool,
``neutral_index`` () int, ``meters_per_unit`` () float, ``weights`` (K, B) float and
``weight_names`` (B,) str (arkit drafts; empty otherwise).
"""

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lipsync.errors import InputError
from lipsync.meshes import read_polygon_mesh

SCHEMA = Path(__file__).with_name("data") / "character.schema.yaml"
#: tracking canonical frame (x subject's left, y down, z away from camera) -> +Y up, +Z to viewer
PERFORMER_AXES = np.diag([1.0, -1.0, -1.0])
#: iBUG-68 points matched by ARKit drafting: inner/outer lips and the lower jaw line
DEFAULT_FIT_POINTS = tuple(range(48, 68)) + tuple(range(4, 13))
#: iBUG-68 points that move with the skull: nose bridge, lower nose, eye corners
ALIGN_POINTS = tuple(range(27, 36)) + (36, 39, 42, 45)
DEFAULT_RIDGE = 1e-3
N_MESH_LANDMARKS = 468


@dataclass
class Character:
    """A character ready for cross-mapping.

    Attributes
    ----------
    name : str
    rest_V : (n, 3) float
        Rest (neutral) vertex positions, mesh units.
    faces : (m, 3) int
        Triangles (polygons fan-triangulated), for MeshIK and rendering.
    face_vertex_counts : (p,) int
    face_vertex_indices : (sum(face_vertex_counts),) int
        The original polygons (quads kept), for export.
    anchors : (a,) int
        Vertices held at rest.
    controls : (c,) int
        Vertices whose targets drive cross-mapping.
    meters_per_unit : float
    landmarks : (68,) int or None
        iBUG-68 vertex ids.
    drafting : dict or None
        ``{"method": "arkit", "names": [...], "paths": [...], "fit_points": [...],
        "ridge": float}`` or ``{"method": "performer", "subdivisions": int}``.
    sculpts : list, dict or str or None
        The YAML's ``sculpts`` entry with paths resolved (see module docstring).
    source : Path or None
        The character YAML (None for the built-in performer).
    rest_mesh_path : Path or None
    vertex_map : scipy.sparse matrix (n, 468) or None
        Performer: landmarks -> vertices (subdivision).
    """

    name: str
    rest_V: np.ndarray
    faces: np.ndarray
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray
    anchors: np.ndarray
    controls: np.ndarray
    meters_per_unit: float
    landmarks: np.ndarray = None
    drafting: dict = None
    sculpts: object = None
    source: Path = None
    rest_mesh_path: Path = None
    vertex_map: object = field(default=None, repr=False)
    _rig: tuple = field(default=None, repr=False)

    @property
    def n_vertices(self):
        return len(self.rest_V)

    @property
    def where(self):
        """What error messages name: the YAML, or the character's name."""
        return self.source if self.source is not None else f"character {self.name!r}"


# --------------------------------------------------------------------------- meshes
def _read_vertices(path):
    """Vertices (n, 3) and triangle count of a mesh file (faster than :func:`lipsync.meshes.read_polygon_mesh`)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    try:
        ms.load_new_mesh(str(path))
    except pymeshlab.PyMeshLabException as exc:
        raise InputError(f"cannot read mesh: {exc}", path) from None
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), dtype=float), int(m.face_number())


def check_sculpt(V, character, where, counts=None, indices=None):
    """Check a sculpt against the character's rest mesh.

    Parameters
    ----------
    V : (n, 3) float
    character : Character
    where : str or Path
        Named in the error (the sculpt file).
    counts, indices : int arrays, optional
        The sculpt file's polygons, compared with the rest mesh's (a polygon may start at
        any of its vertices).

    Raises
    ------
    InputError
        Different vertex count or faces, non-finite positions, degenerate triangles
        (:func:`lipsync.meshes.validate_mesh`).
    """
    from lipsync.meshes import validate_mesh

    V = np.asarray(V)
    n = character.n_vertices
    if V.shape != (n, 3):
        raise InputError(f"sculpt has {len(V)} vertices, the rest mesh has {n}: keep the "
                         "rest mesh's topology and vertex order", where)
    if counts is not None:
        same = (len(counts) == len(character.face_vertex_counts)
                and np.array_equal(counts, character.face_vertex_counts)
                and np.array_equal(_canonical_polygons(counts, indices),
                                   _canonical_polygons(character.face_vertex_counts,
                                                       character.face_vertex_indices)))
        if not same:
            first = _first_face_difference(counts, indices, character)
            raise InputError(f"sculpt faces differ from the rest mesh's ({len(counts)} vs "
                             f"{len(character.face_vertex_counts)} faces, first difference at "
                             f"face {first}): keep the topology", where)
    validate_mesh(V, character.faces, where)


def _canonical_polygons(counts, indices):
    """Polygons rotated to start at their smallest vertex id (same orientation).

    Mesh readers and DCC tools may start a polygon at any of its vertices; the face is the
    same.
    """
    counts = np.asarray(counts)
    indices = np.asarray(indices).copy()
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    for k in np.unique(counts):
        sel = starts[counts == k][:, None] + np.arange(k)
        poly = indices[sel]
        shift = np.argmin(poly, axis=1)
        indices[sel] = np.take_along_axis(poly, (np.arange(k) + shift[:, None]) % k, axis=1)
    return indices


def _first_face_difference(counts, indices, character):
    a = _canonical_polygons(counts, indices)
    b = _canonical_polygons(character.face_vertex_counts, character.face_vertex_indices)
    off_a, off_b = np.r_[0, np.cumsum(counts)], np.r_[0, np.cumsum(character.face_vertex_counts)]
    for f in range(min(len(counts), len(character.face_vertex_counts))):
        if not np.array_equal(a[off_a[f]:off_a[f + 1]], b[off_b[f]:off_b[f + 1]]):
            return f
    return min(len(counts), len(character.face_vertex_counts))


def read_sculpt(path, character):
    """Read one sculpt file and check it (:func:`check_sculpt`); returns (n, 3) float."""
    V, _, counts, indices = read_polygon_mesh(path)
    check_sculpt(V, character, path, counts, indices)
    return V

# --------------------------------------------------------------------------- YAML
def _schema():
    import yaml

    return yaml.safe_load(SCHEMA.read_text(encoding="utf-8"))


def _validate(doc, path):
    import jsonschema

    validator = jsonschema.Draft202012Validator(_schema())
    errors = sorted(validator.iter_errors(doc), key=lambda e: (len(e.absolute_path), e.message))
    if errors:
        err = jsonschema.exceptions.best_match(errors)
        key = ".".join(str(p) for p in err.absolute_path) or "(top level)"
        raise InputError(f"character file breaks its schema at {key}: {err.message}", path)


def _expand(value, folder, data_root, path):
    """Resolve a path from the YAML: ${LIPSYNC_DATA}, then relative to the YAML's folder."""
    if "${LIPSYNC_DATA}" in value:
        root = os.environ.get("LIPSYNC_DATA") or data_root
        if root is None:
            raise InputError(f"path {value!r} uses ${{LIPSYNC_DATA}}: set the LIPSYNC_DATA "
                             "environment variable or a data_root key", path)
        value = value.replace("${LIPSYNC_DATA}", str(root))
    p = Path(os.path.expanduser(value))
    return p if p.is_absolute() else folder / p


def _vertex_set(spec, key, index_data, landmarks, n, path):
    if isinstance(spec, list):
        ids = np.asarray(spec, dtype=np.int64)
    elif "key" in spec:
        if index_data is None:
            raise InputError(f"{key}: {{key: {spec['key']}}} needs an index_file", path)
        if spec["key"] not in index_data:
            raise InputError(f"{key}: index_file has no list {spec['key']!r} (it has "
                             f"{sorted(index_data)})", path)
        ids = np.asarray(index_data[spec["key"]], dtype=np.int64).ravel()
    else:
        if landmarks is None:
            raise InputError(f"{key}: ibug68 points need a landmarks entry", path)
        ids = landmarks[np.asarray(spec["ibug68"])]
    if ids.size and (ids.min() < 0 or ids.max() >= n):
        bad = ids[(ids < 0) | (ids >= n)]
        raise InputError(f"{key}: vertex ids out of range (mesh has {n} vertices): "
                         f"{bad[:5].tolist()}", path)
    return ids


def load_character(path, keyshapes=None):
    """Read and validate a character.

    Parameters
    ----------
    path : str or Path
        A ``character.yaml``, a folder holding one, or ``"performer"`` (built-in).
    keyshapes : KeyShapes or path, optional
        Needed by performer characters (their rest mesh is the neutral key-shape).

    Returns
    -------
    Character

    Raises
    ------
    InputError
        Missing or unreadable file, schema violation (naming the key), unreadable mesh,
        vertex ids out of range, anchors that are also controls, missing key-shapes for a
        performer character.
    """
    import yaml

    if str(path) == "performer":
        return performer_character(_need_keyshapes(keyshapes, "performer"))
    path = Path(path)
    if path.is_dir():
        path = path / "character.yaml"
    if not path.is_file():
        raise InputError("character file not found", path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise InputError(f"not valid YAML: {exc}", path) from exc
    if isinstance(doc, dict) and isinstance(doc.get("sculpts"), dict):
        doc["sculpts"] = {str(k): v for k, v in doc["sculpts"].items()}
    _validate(doc, path)
    folder = path.resolve().parent
    data_root = doc.get("data_root")
    if data_root is not None:
        data_root = _expand(data_root, folder, None, path)
    resolve = lambda v: _expand(v, folder, data_root, path)  # noqa: E731
    drafting = dict(doc.get("drafting") or {}) or None

    if drafting and drafting["method"] == "performer":
        ks = _need_keyshapes(keyshapes, path)
        character = performer_character(ks, drafting.get("subdivisions", 0), doc["name"])
        n = character.n_vertices
        for key in ("anchors", "controls"):
            if key in doc:
                ids = _vertex_set(doc[key], key, None, character.landmarks, n, path)
                setattr(character, key, ids)
        character.source = path
    else:
        mesh_path = resolve(doc["rest_mesh"])
        if not mesh_path.is_file():
            raise InputError(f"rest_mesh not found: {mesh_path}", path)
        V, F, counts, indices = read_polygon_mesh(mesh_path)
        n = len(V)
        index_data = None
        if "index_file" in doc:
            index_path = resolve(doc["index_file"])
            try:
                index_data = json.loads(index_path.read_text(encoding="utf-8"))
            except (OSError, ValueError) as exc:
                raise InputError(f"cannot read index_file {index_path}: {exc}", path) from exc
        landmarks = None
        if "landmarks" in doc:
            landmarks = _vertex_set(doc["landmarks"], "landmarks", index_data, None, n, path)
            if len(landmarks) != 68:
                raise InputError(f"landmarks: need 68 iBUG vertex ids, got {len(landmarks)}",
                                 path)
        character = Character(
            name=doc["name"], rest_V=V, faces=F,
            face_vertex_counts=counts, face_vertex_indices=indices,
            anchors=_vertex_set(doc["anchors"], "anchors", index_data, landmarks, n, path),
            controls=_vertex_set(doc["controls"], "controls", index_data, landmarks, n, path),
            meters_per_unit=float(doc["meters_per_unit"]), landmarks=landmarks,
            source=path, rest_mesh_path=mesh_path)
        check_sculpt(V, character, mesh_path)
        if drafting:
            names = list(drafting["names"])
            blend_folder = resolve(drafting["folder"])
            drafting = {"method": "arkit", "names": names,
                        "paths": [blend_folder / f"{nm}.obj" for nm in names],
                        "fit_points": list(drafting.get("fit_points", DEFAULT_FIT_POINTS)),
                        "ridge": float(drafting.get("ridge", DEFAULT_RIDGE))}
            missing = [str(p) for p in drafting["paths"] if not p.is_file()]
            if missing:
                raise InputError(f"drafting: blendshape files not found: {missing[:3]}", path)
        character.drafting = drafting
    both = np.intersect1d(character.anchors, character.controls)
    if both.size:
        raise InputError(f"vertices {both[:5].tolist()} are both anchors and controls", path)
    character.sculpts = _resolve_sculpts(doc.get("sculpts"), resolve)
    return character


def character_files(path):
    """Every file a character definition reads: YAML, meshes, index file, sculpts.

    Cheap (parses the YAML, reads no mesh): the workflow lists these as inputs so that
    editing any of them (e.g. a refined sculpt) reruns what depends on the character.

    Parameters
    ----------
    path : str or Path
        ``character.yaml`` or its folder; ``"performer"`` has no files.

    Returns
    -------
    list of Path
        Existing files only; :func:`load_character` reports missing ones.
    """
    import glob

    import yaml

    if str(path) == "performer":
        return []
    path = Path(path)
    if path.is_dir():
        path = path / "character.yaml"
    if not path.is_file():
        raise InputError("character file not found", path)
    doc = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    folder = path.resolve().parent
    data_root = doc.get("data_root")
    if data_root is not None:
        data_root = _expand(data_root, folder, None, path)
    resolve = lambda v: _expand(v, folder, data_root, path)  # noqa: E731
    files = [path]
    for key in ("rest_mesh", "index_file"):
        if isinstance(doc.get(key), str):
            files.append(resolve(doc[key]))
    drafting = doc.get("drafting") or {}
    if drafting.get("method") == "arkit" and "folder" in drafting:
        blend_folder = resolve(drafting["folder"])
        files += [blend_folder / f"{name}.obj" for name in drafting.get("names", [])]
    sculpts = doc.get("sculpts")
    if isinstance(sculpts, list):
        files += [resolve(p) for p in sculpts]
    elif isinstance(sculpts, dict):
        files += [resolve(p) for p in sculpts.values()]
    elif isinstance(sculpts, str):
        files += [Path(p) for p in sorted(glob.glob(str(folder / sculpts.replace("{index}", "*"))))]
    return [f for f in files if Path(f).is_file()]


def _character_doc(path):
    import yaml

    path = Path(path)
    if path.is_dir():
        path = path / "character.yaml"
    if not path.is_file():
        raise InputError("character file not found", path)
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    if not isinstance(doc, dict) or not isinstance(doc.get("name"), str):
        raise InputError("character file breaks its schema at name: a name is required", path)
    return doc


def character_name(path):
    """The ``name`` of a character (``"performer"`` for the built-in one), from its YAML."""
    return "performer" if str(path) == "performer" else _character_doc(path)["name"]


def character_drafting(path):
    """The drafting method of a character (``"performer"``, ``"arkit"`` or None)."""
    if str(path) == "performer":
        return "performer"
    return (_character_doc(path).get("drafting") or {}).get("method")


def _resolve_sculpts(spec, resolve):
    if spec is None:
        return None
    if isinstance(spec, list):
        return [resolve(p) for p in spec]
    if isinstance(spec, dict):
        return {int(k): resolve(v) for k, v in spec.items()}
    return spec  # template, resolved per index


def _need_keyshapes(keyshapes, where):
    if keyshapes is None:
        raise InputError("a performer character needs the key-shapes (its rest mesh is the "
                         "neutral key-shape)", where)
    if isinstance(keyshapes, (str, Path)):
        from lipsync.keyshapes import load_keyshapes

        return load_keyshapes(keyshapes)
    return keyshapes


# --------------------------------------------------------------------------- performer
def mediapipe_triangles():
    """Triangles of mediapipe's face mesh tessellation on landmarks 0..467.

    Returns
    -------
    (852, 3) int
        Faces of ``FACEMESH_TESSELATION``: every 3-cycle of its edge graph except those
        whose three edges each lie on three 3-cycles (the two cycles around the interior
        valence-3 vertices 102 and 331, which are not faces), consistently oriented (the
        sign is fixed later on geometry).
    """
    from mediapipe.python.solutions.face_mesh_connections import FACEMESH_TESSELATION

    edges = np.unique(np.sort(np.asarray(sorted(FACEMESH_TESSELATION)), axis=1), axis=0)
    n = N_MESH_LANDMARKS
    adj = [set() for _ in range(n)]
    for a, b in edges:
        adj[a].add(b)
        adj[b].add(a)
    tris = sorted({tuple(sorted((a, b, c))) for a, b in edges for c in adj[a] & adj[b]})
    tris = np.asarray(tris)
    edge_count = {}
    for t in tris:
        for e in ((t[0], t[1]), (t[0], t[2]), (t[1], t[2])):
            edge_count[e] = edge_count.get(e, 0) + 1
    spurious = np.array([all(edge_count[e] == 3 for e in ((t[0], t[1]), (t[0], t[2]), (t[1], t[2])))
                         for t in tris])
    return _orient(tris[~spurious])


def _orient(tris):
    """Flip triangles so every shared edge is walked in opposite directions (BFS)."""
    tris = tris.copy()
    by_edge = {}
    for f, t in enumerate(tris):
        for i in range(3):
            by_edge.setdefault(frozenset((t[i], t[(i + 1) % 3])), []).append(f)
    done = np.zeros(len(tris), dtype=bool)
    for seed in range(len(tris)):
        if done[seed]:
            continue
        done[seed] = True
        queue = [seed]
        while queue:
            f = queue.pop()
            t = tris[f]
            for i in range(3):
                a, b = t[i], t[(i + 1) % 3]
                for g in by_edge[frozenset((a, b))]:
                    if done[g]:
                        continue
                    u = tris[g]
                    same_direction = any(u[j] == a and u[(j + 1) % 3] == b for j in range(3))
                    if same_direction:
                        tris[g] = u[::-1]
                    done[g] = True
                    queue.append(g)
    return tris


def midpoint_subdivision(faces, n, steps=1):
    """Split every triangle into four at its edge midpoints, ``steps`` times.

    Parameters
    ----------
    faces : (m, 3) int
    n : int
        Vertex count.
    steps : int

    Returns
    -------
    faces : (m * 4**steps, 3) int
        Same orientation; vertices 0..n-1 keep their ids.
    S : scipy.sparse.csr_matrix (n', n)
        New vertex positions = ``S @ V`` for any vertex positions ``V`` (n, 3).
    """
    import scipy.sparse as sp

    S = sp.identity(n, format="csr")
    for _ in range(steps):
        m = len(faces)
        e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        uniq, inv = np.unique(np.sort(e, axis=1), axis=0, return_inverse=True)
        mid = n + inv.reshape(3, m).T  # midpoint ids of edges 01, 12, 20
        a, b, c = faces.T
        ab, bc, ca = mid.T
        faces = np.concatenate([np.c_[a, ab, ca], np.c_[ab, b, bc], np.c_[ca, bc, c],
                                np.c_[ab, bc, ca]])
        k = len(uniq)
        rows = np.r_[np.arange(n), np.repeat(np.arange(n, n + k), 2)]
        cols = np.r_[np.arange(n), uniq.ravel()]
        vals = np.r_[np.ones(n), np.full(2 * k, 0.5)]
        step = sp.csr_matrix((vals, (rows, cols)), shape=(n + k, n))
        S = step @ S
        n += k
    return faces, S.tocsr()


def performer_character(keyshapes, subdivisions=0, name="performer"):
    """The actor's own face as a character (module docstring).

    Parameters
    ----------
    keyshapes : KeyShapes
        Fitted key-shapes (``canonical_`` (K, 478, 3), ``neutral_index_``).
    subdivisions : int
        Midpoint subdivision steps.
    name : str

    Returns
    -------
    Character
        ``drafting = {"method": "performer", "subdivisions": subdivisions}``.
    """
    from lipsync import landmarks as lm

    faces = mediapipe_triangles()
    neutral = _performer_points(keyshapes.canonical_[keyshapes.neutral_index_])
    if not np.isfinite(neutral).all():
        raise InputError("neutral key-shape has non-finite landmarks", "keyshapes")
    normals = np.cross(neutral[faces[:, 1]] - neutral[faces[:, 0]],
                       neutral[faces[:, 2]] - neutral[faces[:, 0]])
    if normals[:, 2].sum() < 0:  # face the viewer (+Z)
        faces = faces[:, ::-1].copy()
    faces, S = midpoint_subdivision(faces, N_MESH_LANDMARKS, subdivisions)
    faces = faces.astype(np.int64)
    return Character(
        name=name, rest_V=S @ neutral, faces=faces,
        face_vertex_counts=np.full(len(faces), 3, dtype=np.int64),
        face_vertex_indices=faces.ravel().copy(),
        anchors=np.asarray(lm.STABLE, dtype=np.int64),
        controls=np.asarray(lm.MOUTH_AND_JAW, dtype=np.int64),
        meters_per_unit=0.01, landmarks=np.asarray(lm.MEDIAPIPE_TO_IBUG68, dtype=np.int64),
        drafting={"method": "performer", "subdivisions": int(subdivisions)}, vertex_map=S)


def _performer_points(canonical):
    """Canonical landmarks (..., 478, 3) -> mesh points (..., 468, 3) in +Y up / +Z frame."""
    return np.asarray(canonical, dtype=float)[..., :N_MESH_LANDMARKS, :] @ PERFORMER_AXES.T


# --------------------------------------------------------------------------- drafting
def load_rig(character):
    """The ARKit blendshape displacements ``shape_b - rest`` (B, n, 3) (cached, checked)."""
    if character._rig is None:
        deltas = np.empty((len(character.drafting["paths"]), character.n_vertices, 3))
        for b, p in enumerate(character.drafting["paths"]):
            V, n_triangles = _read_vertices(p)
            if V.shape != character.rest_V.shape or n_triangles != len(character.faces):
                raise InputError(f"blendshape has {len(V)} vertices / {n_triangles} triangles, "
                                 f"the rest mesh {character.n_vertices} / "
                                 f"{len(character.faces)}: not the rest mesh's topology", p)
            deltas[b] = V - character.rest_V
        character._rig = tuple(character.drafting["names"]), deltas
    return character._rig


def _similarity(src, dst):
    """Least-squares ``dst ≈ s R src + t`` (Umeyama), proper rotation."""
    from lipsync.tracking import umeyama

    s, R, t = umeyama(src[None], dst[None])
    return float(s[0]), R[0], t[0]


def align_keyshapes(keyshapes):
    """Key-shape landmarks (K, 478, 3) moved onto the neutral key-shape's skull.

    Each key-shape gets the similarity that best maps its ``lipsync.landmarks.STABLE``
    points onto the neutral's: clips tracked with different templates sit in slightly
    different canonical frames (lipsync.tracking), which would otherwise read as mouth motion.
    """
    from lipsync import landmarks as lm

    canon = np.asarray(keyshapes.canonical_, dtype=float)
    stable = np.asarray(lm.STABLE)
    ref = np.broadcast_to(canon[keyshapes.neutral_index_, stable], (len(canon), len(stable), 3))
    from lipsync.tracking import umeyama

    s, R, t = umeyama(canon[:, stable], ref)
    return s[:, None, None] * np.einsum("kij,knj->kni", R, canon) + t[:, None, :]


def arkit_weights(character, keyshapes):
    """Blendshape weights in [0, 1] that match each key-shape's mouth displacement.

    Parameters
    ----------
    character : Character
        With ``drafting["method"] == "arkit"`` and ``landmarks``.
    keyshapes : KeyShapes

    Returns
    -------
    weights : (K, B) float
        In [0, 1], columns in ``character.drafting["names"]`` order.
    residual : (K,) float
        RMS landmark mismatch after fitting, mesh units.
    """
    from scipy.optimize import lsq_linear

    from lipsync import landmarks as lm

    names, deltas = load_rig(character)
    fit = np.asarray(character.drafting["fit_points"])
    align = np.asarray(ALIGN_POINTS)
    canon = _performer_points(align_keyshapes(keyshapes))[:, lm.MEDIAPIPE_TO_IBUG68]
    neutral = canon[keyshapes.neutral_index_]
    s, R, _ = _similarity(neutral[align], character.rest_V[character.landmarks[align]])
    disp = s * (canon[:, fit] - neutral[fit]) @ R.T  # (K, f, 3) in character units
    A = deltas[:, character.landmarks[fit]].reshape(len(names), -1).T  # (3f, B)
    ridge = character.drafting["ridge"] * np.mean((A ** 2).sum(0))
    A_aug = np.vstack([A, np.sqrt(ridge) * np.eye(len(names))])
    weights = np.empty((len(disp), len(names)))
    residual = np.empty(len(disp))
    for k, d in enumerate(disp):
        b = np.r_[d.ravel(), np.zeros(len(names))]
        res = lsq_linear(A_aug, b, bounds=(0.0, 1.0), method="bvls")
        weights[k] = np.clip(res.x, 0.0, 1.0)
        residual[k] = np.sqrt(np.mean((A @ weights[k] - d.ravel()) ** 2))
    return weights, residual


def draft_sculpts(character, keyshapes):
    """Draft one sculpt per key-shape with the character's drafting method.

    Returns
    -------
    drafts : (K, n, 3) float
    weights : (K, B) float or None
        ARKit weights (None for performer).
    names : list of str
        Blendshape names of the weight columns (empty for performer).

    Raises
    ------
    InputError
        The character has no drafting method.
    """
    method = (character.drafting or {}).get("method")
    if method == "performer":
        pts = _performer_points(keyshapes.canonical_)
        drafts = np.stack([character.vertex_map @ p for p in pts])
        return drafts, None, []
    if method == "arkit":
        names, deltas = load_rig(character)
        weights, _ = arkit_weights(character, keyshapes)
        drafts = character.rest_V + np.einsum("kb,bnd->knd", weights, deltas)
        return drafts, weights, list(names)
    raise InputError("the character has no drafting method: give a sculpt for every "
                     "key-shape or a drafting entry", character.where)


def refined_sculpt_paths(character, n_keyshapes):
    """Key-shape index -> refined sculpt file, checked against the key-shape count.

    Raises
    ------
    InputError
        A list of sculpts whose length is not the key-shape count, a mapping naming an index
        >= K, a missing file, or (without drafting) a key-shape without a sculpt.
    """
    spec, where = character.sculpts, character.where
    if spec is None:
        paths = {}
    elif isinstance(spec, list):
        if len(spec) != n_keyshapes:
            raise InputError(f"sculpts: {len(spec)} sculpts listed for {n_keyshapes} key-shapes "
                             "(one per key-shape, in key-shape order)", where)
        paths = dict(enumerate(spec))
    elif isinstance(spec, dict):
        bad = sorted(k for k in spec if k >= n_keyshapes)
        if bad:
            raise InputError(f"sculpts: key-shape indices {bad} out of range (there are "
                             f"{n_keyshapes} key-shapes)", where)
        paths = dict(spec)
    else:
        folder = (character.source.resolve().parent if character.source is not None
                  else Path.cwd())
        paths = {}
        for k in range(n_keyshapes):
            p = folder / spec.format(index=k)
            if p.is_file() or not character.drafting:
                paths[k] = p
    for k, p in paths.items():
        if not Path(p).is_file():
            raise InputError(f"sculpts: the sculpt for key-shape {k} is missing: {p}", where)
    if not character.drafting:
        missing = [k for k in range(n_keyshapes) if k not in paths]
        if missing:
            raise InputError(f"sculpts: no sculpt for key-shape indices {missing} and no "
                             "drafting method", where)
    return paths


def character_sculpts(character, keyshapes, drafts=None):
    """One sculpt per key-shape: the refined file where the YAML names one, else the draft.

    Parameters
    ----------
    character : Character
    keyshapes : KeyShapes
    drafts : (K, n, 3) float, optional
        From :func:`draft_sculpts` (drafted here when needed and not given).

    Returns
    -------
    sculpts : (K, n, 3) float
    refined : (K,) bool
        Which came from an artist's file.
    """
    K = int(keyshapes.n_keyshapes_)
    paths = refined_sculpt_paths(character, K)
    if len(paths) < K and drafts is None:
        drafts = draft_sculpts(character, keyshapes)[0]
    sculpts = (np.empty((K, character.n_vertices, 3)) if drafts is None
               else np.array(drafts, dtype=float, copy=True))
    refined = np.zeros(K, dtype=bool)
    for k, p in paths.items():
        sculpts[k] = read_sculpt(p, character)
        refined[k] = True
    return sculpts, refined


# --------------------------------------------------------------------------- cross-mapping
def control_targets(weights, sculpts, control_ids, neutral_index=None):
    """Control vertex targets of each frame from its key-shape blend weights.

    Parameters
    ----------
    weights : (T, K) float
        NNLS blend weights of the frames (Eq. 1).
    sculpts : (K, n, 3) float
    control_ids : (c,) int
    neutral_index : int, optional
        With it, the weights' shortfall from one goes to the neutral sculpt:
        ``c_neutral + sum_i w_i (c_i - c_neutral)``. NNLS weights need not sum to one, and
        the plain ``sum_i w_i c_i`` then scales the controls about the model origin (a
        frame with weights summing to 0.9 pulls a face 10 cm from the origin 1 cm inwards),
        which is not a mouth shape; blending displacements from the neutral sculpt keeps
        the targets affine combinations (invariant to where the model sits), a zero-weight
        frame at the neutral face, and is exact for weights summing to one. Without it, the
        plain sum (the paper's formula).

    Returns
    -------
    (T, c, 3) float
    """
    weights = np.asarray(weights, dtype=float)
    C = np.asarray(sculpts, dtype=float)[:, np.asarray(control_ids)]
    if neutral_index is None:
        return np.einsum("tk,kcd->tcd", weights, C)
    return C[neutral_index] + np.einsum("tk,kcd->tcd", weights, C - C[neutral_index])


# --------------------------------------------------------------------------- outputs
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


def save_sculpts(path, character, sculpts, refined, neutral_index, weights=None, names=()):
    """Write the sculpts NPZ (module docstring), atomically."""
    from lipsync.atomic import save_npz

    save_npz(path, sculpts=np.asarray(sculpts, dtype=float), faces=character.faces,
             rest=np.asarray(character.rest_V, dtype=float),
             face_vertex_counts=np.asarray(character.face_vertex_counts),
             face_vertex_indices=np.asarray(character.face_vertex_indices),
             name=np.asarray(character.name), anchors=character.anchors,
             landmarks=np.zeros(0, dtype=np.int64) if character.landmarks is None
             else np.asarray(character.landmarks), controls=character.controls,
             refined=np.asarray(refined, dtype=bool), neutral_index=np.asarray(neutral_index),
             meters_per_unit=np.asarray(character.meters_per_unit),
             weights=np.zeros((len(sculpts), 0)) if weights is None else np.asarray(weights),
             weight_names=np.asarray(list(names), dtype=str))


def load_sculpts(path):
    """Read a sculpts NPZ into a dict of arrays (module docstring).

    Raises
    ------
    InputError
        Unreadable file or missing fields.
    """
    fields = ("sculpts", "faces", "rest", "face_vertex_counts", "face_vertex_indices", "name",
              "landmarks", "anchors", "controls", "refined", "neutral_index", "meters_per_unit", "weights",
              "weight_names")
    try:
        with np.load(path, allow_pickle=False) as npz:
            out = {k: npz[k] for k in fields}
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"not a readable sculpts file: {exc}", path) from exc
    return out


# --------------------------------------------------------------------------- sheet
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
