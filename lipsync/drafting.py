"""Sculpt drafts of a character, one per key-shape, and the choice between draft and refined sculpt.

A key-shape without an artist's refined sculpt (the character YAML's ``sculpts:``, see
:mod:`lipsync.characters`) is drafted with the character's ``drafting`` method:

``performer``: sculpt k is key-shape k's canonical landmarks in the mesh frame
(:func:`lipsync.mediapipe_mesh.performer_points`), mapped through the character's
``vertex_map`` (midpoint subdivision; the identity without it).

``arkit``: a character with ARKit-style blendshapes of its own topology. Each key-shape is
first moved onto the neutral key-shape's skull (similarity on ``lipsync.landmarks.STABLE``:
clips tracked with different templates sit in slightly different canonical frames). The
displacement of its iBUG-68 ``fit_points`` (default mouth 48-67 and lower jaw 4-12, through
``lipsync.landmarks.MEDIAPIPE_TO_IBUG68``) from the neutral key-shape is then carried into
the character's frame by the similarity (Umeyama: rotation, which includes the
:data:`lipsync.mediapipe_mesh.PERFORMER_AXES` flip, and the face-size ratio) that maps the
neutral key-shape's iBUG nose and eye-corner points (:data:`ALIGN_POINTS`: 27-35, 36, 39,
42, 45) onto the character's (the YAML's ``landmarks``), and matched by weights in [0, 1]
(``scipy.optimize.lsq_linear``, bounded, jaw-line points (iBUG 0-16) weighted by
``jaw_line_weight`` against the lips' 1, with a ridge of ``ridge`` times the mean squared
column norm); the draft is ``rest + sum_b w_b (shape_b - rest)``. The blendshapes are the
OBJ files ``<drafting folder>/<name>.obj``, with the rest mesh's vertices and faces.
"""

from pathlib import Path

import numpy as np

from lipsync.characters import read_sculpt
from lipsync.errors import InputError
from lipsync.mediapipe_mesh import performer_points

#: iBUG-68 points that move with the skull: nose bridge, lower nose, eye corners
ALIGN_POINTS = tuple(range(27, 36)) + (36, 39, 42, 45)


# --------------------------------------------------------------------------- ARKit rig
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


def load_rig(character):
    """The ARKit blendshapes of an ``arkit`` character, read once and cached on it.

    Returns
    -------
    names : tuple of str
        ``character.drafting["names"]``.
    deltas : (B, n, 3) float
        ``shape_b - rest``, mesh units.

    Raises
    ------
    InputError
        A blendshape file that is unreadable or not of the rest mesh's topology (named).
    """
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
    from lipsync.tracking import umeyama

    canon = np.asarray(keyshapes.canonical_, dtype=float)
    stable = np.asarray(lm.STABLE)
    ref = np.broadcast_to(canon[keyshapes.neutral_index_, stable], (len(canon), len(stable), 3))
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
    canon = performer_points(align_keyshapes(keyshapes))[:, lm.MEDIAPIPE_TO_IBUG68]
    neutral = canon[keyshapes.neutral_index_]
    s, R, _ = _similarity(neutral[align], character.rest_V[character.landmarks[align]])
    disp = s * (canon[:, fit] - neutral[fit]) @ R.T  # (K, f, 3) in character units
    A = deltas[:, character.landmarks[fit]].reshape(len(names), -1).T  # (3f, B)
    row_weight = np.repeat(np.where(fit <= 16, character.drafting["jaw_line_weight"], 1.0), 3)
    A_fit = row_weight[:, None] * A
    ridge = character.drafting["ridge"] * np.mean((A_fit ** 2).sum(0))
    A_aug = np.vstack([A_fit, np.sqrt(ridge) * np.eye(len(names))])
    weights = np.empty((len(disp), len(names)))
    residual = np.empty(len(disp))
    for k, d in enumerate(disp):
        b = np.r_[row_weight * d.ravel(), np.zeros(len(names))]
        res = lsq_linear(A_aug, b, bounds=(0.0, 1.0), method="bvls")
        weights[k] = np.clip(res.x, 0.0, 1.0)
        residual[k] = np.sqrt(np.mean((A @ weights[k] - d.ravel()) ** 2))
    return weights, residual


def draft_sculpts(character, keyshapes):
    """Draft one sculpt per key-shape with the character's drafting method.

    Parameters
    ----------
    character : Character
    keyshapes : KeyShapes
        Fitted key-shapes (``canonical_`` (K, 478, 3), ``neutral_index_``).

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
        pts = performer_points(keyshapes.canonical_)
        drafts = np.stack([character.vertex_map @ p for p in pts])
        return drafts, None, []
    if method == "arkit":
        names, deltas = load_rig(character)
        weights, _ = arkit_weights(character, keyshapes)
        drafts = character.rest_V + np.einsum("kb,bnd->knd", weights, deltas)
        return drafts, weights, list(names)
    raise InputError("the character has no drafting method: give a sculpt for every "
                     "key-shape or a drafting entry", character.where)


# --------------------------------------------------------------------------- refined or drafted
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
