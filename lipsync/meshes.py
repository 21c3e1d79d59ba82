"""Triangle-mesh files: read OBJ/PLY (keeping vertex order), write OBJ, check example sets.

Reading goes through pymeshlab, which keeps the file's vertex order (the ids the rest of the
project refers to, e.g. ICT-FaceKit landmark and rigid vertex ids) and splits polygons into
triangles (a quad ``a b c d`` becomes ``a b c``, ``a c d``). Texture coordinates and normals
are ignored. :func:`write_obj` writes ``v x y z`` lines and 1-based ``f i j k`` lines only.
"""

import re
from pathlib import Path

import numpy as np

from lipsync.atomic import atomic_path
from lipsync.errors import InputError


def read_polygon_mesh(path):
    """Read an OBJ or PLY mesh with its polygons as well as their triangulation.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    V : (n, 3) float64
        Vertex positions, in file order (units of the file).
    F : (m, 3) int64
        Triangles (polygons are triangulated).
    counts : (p,) int64
        Vertices of each polygon (quads kept), for export.
    indices : (sum(counts),) int64
        The polygons' vertex ids, concatenated.

    Raises
    ------
    InputError
        Missing or unreadable file, no faces, or NaN/infinite positions.
    """
    import pymeshlab

    path = Path(path)
    if not path.is_file():
        raise InputError("mesh file not found", path)
    if path.suffix.lower() not in (".obj", ".ply"):
        raise InputError("unsupported mesh format (use .obj or .ply)", path)
    ms = pymeshlab.MeshSet()
    try:
        ms.load_new_mesh(str(path))
    except pymeshlab.PyMeshLabException as exc:
        raise InputError(f"cannot read mesh: {exc}", path) from None
    if path.suffix.lower() == ".obj":
        # pymeshlab silently drops faces that touch non-numeric vertices; check the text
        text = path.read_bytes()
        if re.search(rb"^v\s[^\n]*(nan|inf)", text, re.M | re.I):
            raise InputError("mesh has NaN or infinite vertex positions", path)
    mesh = ms.current_mesh()
    V = np.array(mesh.vertex_matrix(), dtype=np.float64)
    F = np.array(mesh.face_matrix(), dtype=np.int64)
    if len(F) == 0:
        raise InputError("mesh has no faces", path)
    if not np.all(np.isfinite(V)):
        raise InputError("mesh has NaN or infinite vertex positions", path)
    polygons = mesh.polygonal_face_list()
    counts = np.array([len(p) for p in polygons], dtype=np.int64)
    indices = np.concatenate(polygons).astype(np.int64)
    return V, F, counts, indices


def read_mesh(path):
    """Read an OBJ or PLY mesh as triangles.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    V : (n, 3) float64
        Vertex positions, in file order (units of the file).
    F : (m, 3) int64
        Triangles (polygons are triangulated).

    Raises
    ------
    InputError
        Missing or unreadable file, no faces, or NaN/infinite positions.
    """
    V, F, _, _ = read_polygon_mesh(path)
    return V, F


def write_obj(path, V, F):
    """Write ``V (n,3)`` and ``F (m,3)`` as a plain OBJ, atomically."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    with atomic_path(path, suffix=".obj") as tmp, open(tmp, "w") as fh:
        np.savetxt(fh, V, fmt="v %.9g %.9g %.9g")
        np.savetxt(fh, F + 1, fmt="f %d %d %d")


def validate_mesh(V, F, name=None):
    """Check shapes, finiteness, face ids and zero-area triangles; raise InputError naming ``name``."""
    V = np.asarray(V)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3:
        raise InputError(f"vertices must have shape (n, 3), got {V.shape}", name)
    if F.ndim != 2 or F.shape[1] != 3:
        raise InputError(f"faces must have shape (m, 3), got {F.shape}", name)
    if not np.all(np.isfinite(V)):
        raise InputError("NaN or infinite vertex positions", name)
    if F.min() < 0 or F.max() >= len(V):
        raise InputError(f"face vertex ids outside 0..{len(V) - 1}", name)
    e1 = V[F[:, 1]] - V[F[:, 0]]
    e2 = V[F[:, 2]] - V[F[:, 0]]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    scale = max(float(np.max(np.ptp(V, axis=0))) ** 2, 1e-300)
    bad = np.nonzero(~(area > 1e-14 * scale))[0]
    if len(bad):
        raise InputError(f"{len(bad)} degenerate (zero-area) triangles, e.g. {bad[:5].tolist()}", name)


def read_examples(rest_path, example_paths):
    """Read a rest mesh and example meshes that must share its topology.

    Parameters
    ----------
    rest_path : path
    example_paths : sequence of paths

    Returns
    -------
    V : (n, 3) float
    F : (m, 3) int
    X : (K, n, 3) float

    Raises
    ------
    InputError
        Naming the first example whose vertex count or faces differ from the rest mesh.
    """
    V, F = read_mesh(rest_path)
    validate_mesh(V, F, rest_path)
    X = np.empty((len(example_paths), len(V), 3))
    for k, p in enumerate(example_paths):
        Vk, Fk = read_mesh(p)
        if len(Vk) != len(V):
            raise InputError(f"has {len(Vk)} vertices, the rest mesh {rest_path} has {len(V)}", p)
        if Fk.shape != F.shape or not np.array_equal(Fk, F):
            raise InputError(f"faces differ from the rest mesh {rest_path} (same topology required)", p)
        X[k] = Vk
    return V, F, X
