"""mediapipe's face mesh as a triangle mesh: its faces, midpoint subdivision, the mesh frame.

Topology: the 852 triangles of mediapipe's ``FACEMESH_TESSELATION`` on landmarks 0..467
(the 3-cycles of its edge graph minus the two that enclose a valence-3 vertex; the edge set
holds no more faces, so the 898 of mediapipe's canonical model cannot be recovered from it;
the iris points 468..477 are not in the tessellation and are dropped). Points come from the
tracking's canonical frame (x the subject's left, +y down, +z away from the camera) and are
turned by :data:`PERFORMER_AXES` into the mesh frame (+Y up, looking down +Z), canonical cm.
Midpoint subdivision is a fixed sparse linear map from the 468 landmarks to the vertices (the
468 original vertices keep their ids and positions). The performer character
(:func:`lipsync.characters.performer_character`) is built from these.
"""

import numpy as np

#: tracking canonical frame (x subject's left, y down, z away from camera) -> +Y up, +Z to viewer
PERFORMER_AXES = np.diag([1.0, -1.0, -1.0])
#: landmarks in the tessellation (the iris points 468..477 are not)
N_MESH_LANDMARKS = 468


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


def performer_points(canonical):
    """Tracked landmarks as face-mesh points in the mesh frame.

    Parameters
    ----------
    canonical : (..., 478, 3) float
        Canonical landmarks (:mod:`lipsync.tracking`; the iris points are dropped).

    Returns
    -------
    (..., 468, 3) float
        Turned by :data:`PERFORMER_AXES` (+Y up, +Z towards the viewer), canonical cm.
    """
    return np.asarray(canonical, dtype=float)[..., :N_MESH_LANDMARKS, :] @ PERFORMER_AXES.T
