"""Named landmark index sets of mediapipe's 478-point face mesh, and the iBUG-68 table.

Index conventions (mediapipe FaceMesh with ``refine_landmarks=True``): 0..467 are the
face mesh, 468..477 the two irises. "Right"/"left" are the *subject's*: in an
unmirrored frontal video the subject's right side is on the image's left (small x).

The lip and contour sets are derived from the edge lists in
``mediapipe.python.solutions.face_mesh_connections`` (loops walked in order), not typed:

- ``LIPS_OUTER``: the outer lip loop of ``FACEMESH_LIPS``, starting at the subject's
  right mouth corner, along the upper lip, then back along the lower lip (20 points);
- ``LIPS_INNER``: the inner (mouth opening) loop, same order (20 points);
- ``LIPS``: both (40 points);
- ``JAW``: the lower part of ``FACEMESH_FACE_OVAL`` from the right cheek (234) through
  the chin (152) to the left cheek (454), ordered image-left to image-right like iBUG
  jaw points 0..16 (21 points);
- ``MOUTH_AND_JAW``: ``LIPS`` then ``JAW`` (61 points), the mouth feature set;
- ``STABLE``: points that move with the skull, not with speech or blinks, for head
  pose (26 points): the upper face oval (temples and forehead, the 15 oval points not in
  ``JAW``), the forehead midline (151, 9, 8), the nose bridge (``FACEMESH_NOSE`` chain
  168-6-197-195) and the four eye corners.
  Eyelids, brows, mouth, jaw and nose tip/wings are left out. The set is mirror
  symmetric (every point's mirror partner is in it).

A few single points are named (mediapipe mesh numbers, checked on real frames in
``tests/test_landmarks.py``): ``EYE_OUTER_CORNERS`` = (33, 263),
``MOUTH_CORNERS`` = (61, 291), ``UPPER_LIP_MID`` = 13 and ``LOWER_LIP_MID`` = 14
(inner lip midpoints, for :func:`mouth_opening`).
"""

import numpy as np

__all__ = [
    "N_LANDMARKS",
    "LIPS_OUTER",
    "LIPS_INNER",
    "LIPS",
    "JAW",
    "MOUTH_AND_JAW",
    "STABLE",
    "EYE_OUTER_CORNERS",
    "EYE_INNER_CORNERS",
    "MOUTH_CORNERS",
    "UPPER_LIP_MID",
    "LOWER_LIP_MID",
    "MEDIAPIPE_TO_IBUG68",
    "IBUG68_MIRROR",
    "mouth_opening",
    "mouth_width",
    "symmetry_permutation",
]

N_LANDMARKS = 478

EYE_OUTER_CORNERS = np.array([33, 263])
EYE_INNER_CORNERS = np.array([133, 362])
MOUTH_CORNERS = np.array([61, 291])
UPPER_LIP_MID = 13
LOWER_LIP_MID = 14
_INNER_CORNERS = (78, 308)
_CHEEKS = (234, 454)
_NOSE_BRIDGE_TOP, _NOSE_BRIDGE_BOTTOM = 168, 195


def _connections():
    """mediapipe's ``face_mesh_connections`` module, loaded without importing mediapipe.

    The file is plain data (frozensets of edges, no imports); importing it through the
    ``mediapipe`` package would load the whole framework (seconds) into every process
    that only needs these index sets.
    """
    import importlib.util
    import sys
    from pathlib import Path

    if "mediapipe.python.solutions.face_mesh_connections" in sys.modules:
        return sys.modules["mediapipe.python.solutions.face_mesh_connections"]
    spec = importlib.util.find_spec("mediapipe")  # a top-level spec does not import the package
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("mediapipe is not installed (needed for its face mesh topology)")
    path = Path(next(iter(spec.submodule_search_locations))) / "python" / "solutions" / "face_mesh_connections.py"
    module_spec = importlib.util.spec_from_file_location("_lipsync_face_mesh_connections", path)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    return module


def _adjacency(edges):
    adj = {}
    for a, b in edges:
        adj.setdefault(a, []).append(b)
        adj.setdefault(b, []).append(a)
    return adj


def _path(adj, start, end, via_first):
    """Walk a chain of degree-2 nodes from ``start`` through ``via_first`` to ``end``."""
    path, prev, node = [start], start, via_first
    while node != end:
        path.append(node)
        nxt = [n for n in adj[node] if n != prev]
        if len(nxt) != 1:
            raise RuntimeError(f"mesh contour is not a simple chain at landmark {node}")
        prev, node = node, nxt[0]
    path.append(end)
    return path


def _lip_loop(adj, right_corner, left_corner):
    # Both loops have a two-branch corner; the upper branch is the one whose walk
    # passes the upper midline point (0 outside, 13 inside).
    first, second = adj[right_corner]
    a = _path(adj, right_corner, left_corner, first)
    b = _path(adj, right_corner, left_corner, second)
    upper, lower = (a, b) if ({0, UPPER_LIP_MID} & set(a)) else (b, a)
    return np.array(upper + lower[-2:0:-1])


def _build():
    c = _connections()
    lips = _adjacency(c.FACEMESH_LIPS)
    outer = _lip_loop(lips, int(MOUTH_CORNERS[0]), int(MOUTH_CORNERS[1]))
    inner = _lip_loop(lips, *_INNER_CORNERS)

    oval = _adjacency(c.FACEMESH_FACE_OVAL)
    chin = 152
    jaw_right = _path(oval, _CHEEKS[0], chin, [n for n in oval[_CHEEKS[0]] if n != 127][0])
    jaw_left = _path(oval, chin, _CHEEKS[1], [n for n in oval[chin] if n not in jaw_right][0])
    jaw = np.array(jaw_right + jaw_left[1:])
    oval_nodes = set(oval)
    upper_oval = sorted(oval_nodes - set(jaw.tolist()) - set(_CHEEKS))

    nose = _adjacency(c.FACEMESH_NOSE)
    bridge = _path(nose, _NOSE_BRIDGE_TOP, _NOSE_BRIDGE_BOTTOM, 6)
    forehead_midline = [151, 9, 8]
    stable = np.array(
        sorted(set(upper_oval) | set(bridge) | set(forehead_midline) | set(EYE_OUTER_CORNERS) | set(EYE_INNER_CORNERS))
    )
    return outer, inner, jaw, stable


LIPS_OUTER, LIPS_INNER, JAW, STABLE = _build()
LIPS = np.concatenate([LIPS_OUTER, LIPS_INNER])
MOUTH_AND_JAW = np.concatenate([LIPS, JAW])

# mediapipe mesh index for each of the 68 iBUG-300W landmarks, in iBUG order
# (0-16 jaw image-left to image-right, 17-21 / 22-26 brows, 27-30 nose bridge,
# 31-35 nostrils, 36-41 / 42-47 eyes, 48-59 outer lips, 60-67 inner lips).
# This is the de-facto standard correspondence that circulates with mediapipe
# face-mesh code (the same 68 numbers are used e.g. by ByteDance's LatentSync and
# by many mediapipe-to-dlib conversion snippets); it is approximate: mediapipe's
# contour points do not sit exactly where iBUG annotators put theirs (jaw points
# are on the face oval, brow points on mediapipe's brow line). Its geometry and
# left/right symmetry are checked on real frames in tests/test_landmarks.py.
MEDIAPIPE_TO_IBUG68 = np.array(
    [
        # jaw 0..16
        162, 234, 93, 58, 172, 136, 149, 148, 152, 377, 378, 365, 397, 288, 323, 454, 389,
        # right brow 17..21, left brow 22..26
        71, 63, 105, 66, 107, 336, 296, 334, 293, 301,
        # nose bridge 27..30, lower nose 31..35
        168, 197, 5, 4, 75, 97, 2, 326, 305,
        # right eye 36..41, left eye 42..47
        33, 160, 158, 133, 153, 144, 362, 385, 387, 263, 373, 380,
        # outer lips 48..59
        61, 39, 37, 0, 267, 269, 291, 405, 314, 17, 84, 181,
        # inner lips 60..67
        78, 82, 13, 312, 308, 317, 14, 87,
    ]
)

# iBUG-68 left/right mirror partner of each point (standard 300-W flip table).
IBUG68_MIRROR = np.array(
    list(range(16, -1, -1))
    + list(range(26, 16, -1))
    + [27, 28, 29, 30]
    + [35, 34, 33, 32, 31]
    + [45, 44, 43, 42, 47, 46, 39, 38, 37, 36, 41, 40]
    + [54, 53, 52, 51, 50, 49, 48, 59, 58, 57, 56, 55]
    + [64, 63, 62, 61, 60, 67, 66, 65]
)


def mouth_opening(canonical):
    """Distance between the inner upper and lower lip midpoints.

    Parameters
    ----------
    canonical : ndarray, shape (T, 478, 3) or (478, 3)
        Landmarks with head pose removed (``canonical`` field of the frame NPZ).

    Returns
    -------
    ndarray, shape (T,) or ()
        In the units of ``canonical`` (cm of the canonical face); NaN for invalid frames.
    """
    canonical = np.asarray(canonical)
    return np.linalg.norm(canonical[..., UPPER_LIP_MID, :] - canonical[..., LOWER_LIP_MID, :], axis=-1)


def mouth_width(canonical):
    """Distance between the mouth corners (:data:`MOUTH_CORNERS`).

    Parameters
    ----------
    canonical : ndarray, shape (T, 478, 3) or (478, 3)

    Returns
    -------
    ndarray, shape (T,) or ()
        In the units of ``canonical``; NaN for invalid frames.
    """
    canonical = np.asarray(canonical)
    return np.linalg.norm(canonical[..., MOUTH_CORNERS[0], :] - canonical[..., MOUTH_CORNERS[1], :], axis=-1)


def symmetry_permutation(points, mirror_axis=0):
    """Left/right partner of every landmark, by nearest neighbour on a mirrored face.

    Parameters
    ----------
    points : ndarray, shape (478, 3)
        A face in a frame whose plane ``x[mirror_axis] = 0`` is the face's symmetry
        plane (the ``template`` of a frame NPZ is such a frame).
    mirror_axis : int

    Returns
    -------
    ndarray, shape (478,), int
        ``perm[i]`` is the landmark at the mirror position of landmark ``i``; an
        involution (one-to-one assignment of the mirrored points to the points,
        Hungarian method), midline points map to themselves.
    """
    from scipy.optimize import linear_sum_assignment
    from scipy.spatial.distance import cdist

    points = np.asarray(points, dtype=np.float64)
    mirrored = points.copy()
    mirrored[:, mirror_axis] *= -1
    perm = np.empty(len(points), dtype=np.intp)
    # eyes/irises are matched among themselves so that a slightly asymmetric face
    # cannot swap an iris point with an eyelid point
    for group in (np.arange(468), np.arange(468, len(points))):
        cost = cdist(mirrored[group], points[group])
        rows, cols = linear_sum_assignment(cost)
        perm[group[rows]] = group[cols]
    # make it an involution: keep pairs that agree, fix the rest to themselves
    bad = perm[perm] != np.arange(len(perm))
    perm[bad] = np.nonzero(bad)[0]
    return perm
