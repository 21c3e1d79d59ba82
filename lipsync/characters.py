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
refined sculpt are drafted when ``drafting`` is set (:mod:`lipsync.drafting`), otherwise
they are an error. ``drafting`` for ``arkit`` (resolved here, defaults filled in):
``folder`` of ``<name>.obj`` blendshapes, ``names``, ``fit_points`` (iBUG-68, default
:data:`DEFAULT_FIT_POINTS`), ``ridge`` (default :data:`DEFAULT_RIDGE`) and
``jaw_line_weight`` (default :data:`DEFAULT_JAW_LINE_WEIGHT`).

The performer (``drafting: {method: performer}``, or the built-in character
``"performer"``, no YAML needed) is the actor's own face on mediapipe's face mesh
(:mod:`lipsync.mediapipe_mesh`): rest = the canonical landmarks of the neutral key-shape in
the mesh frame (+Y up, looking down +Z), with optional midpoint subdivision (``subdivisions``;
its sparse map is the character's ``vertex_map``). Anchors: ``lipsync.landmarks.STABLE``;
controls: ``lipsync.landmarks.MOUTH_AND_JAW``; landmarks: ``MEDIAPIPE_TO_IBUG68``. Units:
canonical cm (``meters_per_unit`` 0.01). A performer YAML may override ``anchors`` and
``controls``.

The sculpts themselves, once drafted or refined, go to the sculpts file
(:mod:`lipsync.sculpts`) and the artist's sculpt request (:mod:`lipsync.sculpt_request`).
"""

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lipsync.errors import InputError
from lipsync.mediapipe_mesh import N_MESH_LANDMARKS, mediapipe_triangles, midpoint_subdivision, performer_points
from lipsync.meshes import read_polygon_mesh

SCHEMA = Path(__file__).with_name("data") / "character.schema.yaml"
#: iBUG-68 points matched by ARKit drafting: inner/outer lips and the lower jaw line
DEFAULT_FIT_POINTS = tuple(range(48, 68)) + tuple(range(4, 13))
#: ARKit drafting ridge, times the mean squared column norm of the fit (lipsync.drafting)
DEFAULT_RIDGE = 1e-3
#: ARKit drafting weight of the jaw-line fit points (iBUG 0-16) against the lips' 1: the
#: tracker's jaw contour slides along the silhouette and is noisier than the lips, and at full
#: weight it holds jawOpen back so far that lip shapes (mouthPress, mouthLowerDown) make the
#: opening instead. Chosen on the 200 GRID s1 clips (K = 20 key-shapes): at 1 the widest
#: key-shape gets jawOpen 0.192, 0.006 less than another, and mouthPress_L 0.63; at 0.25 it
#: gets the largest jawOpen, 0.281, 0.014 ahead, and mouthPress_L 0.14 (Spearman's rho of
#: jawOpen and mouth opening over the key-shapes: 0.78 and 0.75).
DEFAULT_JAW_LINE_WEIGHT = 0.25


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
        "ridge": float, "jaw_line_weight": float}`` or ``{"method": "performer", "subdivisions": int}``.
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


# --------------------------------------------------------------------------- sculpt checks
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
                        "ridge": float(drafting.get("ridge", DEFAULT_RIDGE)),
                        "jaw_line_weight": float(drafting.get("jaw_line_weight", DEFAULT_JAW_LINE_WEIGHT))}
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
    neutral = performer_points(keyshapes.canonical_[keyshapes.neutral_index_])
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
