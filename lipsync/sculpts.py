"""The sculpts file: one sculpt per key-shape with the character's topology, for cross-mapping.

Written by the sculpt step (:func:`save_sculpts`, listed in a one-row manifest that
:func:`sculpts_path` reads), read by cross-mapping, animation, preview and evaluation
(:func:`load_sculpts`). NPZ fields: ``sculpts`` (K, n, 3) float, ``faces``
(m, 3) int, ``rest`` (n, 3) float, ``face_vertex_counts`` (p,) int and
``face_vertex_indices`` (sum of counts,) int (the original polygons, for export), ``name``
() str, ``landmarks`` (68,) int (iBUG-68 vertex ids, empty if unknown), ``anchors`` (a,)
int, ``controls`` (c,) int, ``refined`` (K,) bool, ``neutral_index`` () int,
``meters_per_unit`` () float, ``weights`` (K, B) float and ``weight_names`` (B,) str (the
ARKit weights of the drafts, :mod:`lipsync.drafting`; empty otherwise).

:func:`control_targets` turns a frame's key-shape blend weights into control vertex targets.
"""

import numpy as np

from lipsync.errors import InputError


def save_sculpts(path, character, sculpts, refined, neutral_index, weights=None, names=()):
    """Write the sculpts NPZ (module docstring), atomically.

    Parameters
    ----------
    path : str or Path
    character : Character
        Gives the faces, rest mesh, polygons, name, landmarks, anchors, controls and units.
    sculpts : (K, n, 3) float
    refined : (K,) bool
        Which sculpts are the artist's.
    neutral_index : int
    weights : (K, B) float, optional
        ARKit weights of the drafts.
    names : sequence of str
        Blendshape names of the weight columns.
    """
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


def sculpts_path(manifest):
    """The sculpts NPZ that a character's sculpt manifest lists (one row, a ``sculpts`` column).

    Raises
    ------
    InputError
        The manifest has other than one row or no ``sculpts`` column, or a listed file is
        missing or changed (:func:`lipsync.batches.read_manifest`).
    """
    from lipsync.batches import read_manifest

    rows = read_manifest(manifest)
    if len(rows) != 1:
        raise InputError(f"a sculpt manifest lists one character's sculpts, this one {len(rows)} rows",
                         manifest)
    (entry,) = rows.values()
    if "sculpts" not in entry:
        raise InputError(f"the manifest has no 'sculpts' column (it lists {', '.join(entry)})", manifest)
    return entry["sculpts"]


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
