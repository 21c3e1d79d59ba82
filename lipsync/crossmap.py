"""Cross-mapping: the training performance onto the character, through MeshIK.

For every training frame j the NNLS weights w_j over the key-shapes (Eq. 1) give control
vertex targets ``c_neutral + sum_i w_ij (c_i - c_neutral)`` on the character's sculpts
(:func:`lipsync.sculpts.control_targets`: NNLS weights need not sum to one, and the
shortfall goes to the neutral sculpt). MeshIK (Sumner et al. 2005) then finds the mesh whose
control vertices sit on those targets and that lies in the nonlinear span of the sculpts,
and its blend weights: the MeshIK weights that the phoneme model learns from.

Cross-mapping file (NPZ, one per character, all training clips; :func:`save_crossmap`):
``clips`` (C,) str, ``offsets`` (C + 1,) int (clip c holds rows ``offsets[c]:offsets[c+1]``),
``time`` (N,) s, ``valid`` (N,) bool, ``weights`` (N, K) MeshIK weights (NaN where invalid),
``iterations`` (N,) Gauss-Newton iterations, ``control_error`` (N,) largest control-vertex
distance from its target (mesh units), ``nnls_change`` (N,) max |MeshIK w - NNLS w|.

Cross-mapping table (TSV, one per clip and character, :func:`crossmap_table`): ``frame``,
``time``, ``valid`` (0/1), ``w_0`` .. ``w_{K-1}``, ``iterations``, ``control_error``,
``nnls_change``.
"""

import numpy as np

from lipsync.errors import InputError


def build_meshik(sculpts_file):
    """A :class:`lipsync.meshik.MeshIK` over a character's sculpts.

    Parameters
    ----------
    sculpts_file : mapping
        As returned by :func:`lipsync.sculpts.load_sculpts`.

    Returns
    -------
    lipsync.meshik.MeshIK
        Examples: the K sculpts; rest: the character's rest mesh; anchors: its rigid
        vertices (components without any are anchored automatically).
    """
    from lipsync.meshik import MeshIK

    return MeshIK(
        sculpts_file["rest"], sculpts_file["faces"], sculpts_file["sculpts"],
        anchors=sculpts_file["anchors"], name=str(sculpts_file["name"]),
    )


#: Default Gauss-Newton step tolerance of cross-mapping (:meth:`lipsync.meshik.MeshIK.solve`'s
#: ``tol``); its test checks the meshes against a tight solve of the same energy on ICT frames.
TOL = 1e-4

#: Default ridge strength of cross-mapping (:meth:`lipsync.meshik.MeshIK.solve`'s ``strength``,
#: relative to the mean curvature of the mesh energy's shape directions); chosen by the
#: held-out quality of the mouth models trained on the cross-mapped weights (``python -m
#: lipsync.bench crossmap --quality``, GRID onto the ICT head): the smallest strengths left the
#: flat directions to the solver, and the models fitted on them were worse; from about 1 on the
#: quality no longer changed, and a stronger ridge converges in fewer iterations. The
#: workflow's config key is ``crossmap.regularisation``.
REGULARISATION = 10.0


#: Lanes of the cross-mapping solve (:meth:`lipsync.meshik.MeshIK.solve`, ``chunk * threads``):
#: the frames are cut into this many contiguous segments whatever the number of threads, so
#: the weights do not depend on the machine's cores (cached outputs are shared between
#: machines); 16 a thread on 2 threads, MeshIK's default.
LANES = 32


def _threads(threads):
    """The threads that share :data:`LANES` out evenly: the largest power of two not above
    ``threads`` (and :data:`LANES`)."""
    t = 1
    while 2 * t <= min(max(1, int(threads)), LANES):
        t *= 2
    return t


def nnls_prior(nnls_weights, neutral_index):
    """The weights that make a frame's control targets as a plain linear blend of the sculpts.

    :func:`lipsync.sculpts.control_targets` gives the NNLS weights' shortfall from one to the
    neutral sculpt; these are those weights with the shortfall added to the neutral's, the
    ridge's prior (a frame the sculpts reproduce linearly is pulled toward the weights that
    reproduce it).

    Parameters
    ----------
    nnls_weights : (T, K) float
    neutral_index : int

    Returns
    -------
    (T, K) float
    """
    P = np.array(nnls_weights, dtype=float)
    P[:, neutral_index] += 1.0 - P.sum(axis=1)
    return P


def crossmap_weights(ik, sculpts_file, nnls_weights, tol=TOL, max_iter=30, threads=1,
                     regularisation=REGULARISATION):
    """MeshIK weights of every frame of one clip, or of many clips stacked.

    Parameters
    ----------
    ik : lipsync.meshik.MeshIK
        From :func:`build_meshik` (built once per character).
    sculpts_file : mapping
        The character's sculpts (:func:`lipsync.sculpts.load_sculpts`).
    nnls_weights : (T, K) float
        NNLS weights of the frames, in clip order (clips stacked one after another); rows of
        NaN mark invalid frames. Each frame starts from its NNLS weights (or from the
        previous frame's solution moved as the NNLS weights moved, whichever is better:
        :meth:`lipsync.meshik.MeshIK.solve`, ``sequence=True``).
    tol, max_iter
        Gauss-Newton stopping (:meth:`lipsync.meshik.MeshIK.solve`).
    threads : int
        MeshIK's threads (at most; a power of two, :data:`LANES`). The weights are the same
        whatever the number.
    regularisation : float
        Strength of the ridge toward the frame's NNLS weights (:func:`nnls_prior`;
        :meth:`lipsync.meshik.MeshIK.solve`'s ``strength``). The ICT head's key-shape sculpts
        include near-duplicates (several closed mouths), which leave flat valleys in the mesh
        energy where the weights are barely determined; the ridge makes them unique. 0: the
        seed's plain MeshIK energy.

    Returns
    -------
    dict
        ``weights`` (T, K), ``valid`` (T,) bool, ``iterations`` (T,) int,
        ``control_error`` (T,) float, ``nnls_change`` (T,) float; NaN where invalid.
    """
    from lipsync.sculpts import control_targets

    W = np.asarray(nnls_weights, dtype=float)
    K = len(sculpts_file["sculpts"])
    if W.ndim != 2 or W.shape[1] != K:
        raise InputError(f"weights have shape {W.shape}, the character has {K} sculpts", "crossmap")
    valid = np.isfinite(W).all(axis=1)
    T = len(W)
    out = {
        "weights": np.full((T, K), np.nan),
        "valid": valid,
        "iterations": np.zeros(T, dtype=int),
        "control_error": np.full(T, np.nan),
        "nnls_change": np.full(T, np.nan),
    }
    if not valid.any():
        return out
    controls = sculpts_file["controls"]
    neutral = int(sculpts_file["neutral_index"])
    targets = control_targets(W[valid], sculpts_file["sculpts"], controls, neutral)
    threads = _threads(threads)
    result = ik.solve(controls, targets, w0=W[valid], tol=tol, max_iter=max_iter, return_points=False,
                      threads=threads, chunk=LANES // threads, prior=nnls_prior(W[valid], neutral),
                      strength=regularisation)
    out["weights"][valid] = result.weights
    out["iterations"][valid] = result.iterations
    out["control_error"][valid] = result.control_error
    out["nnls_change"][valid] = np.abs(result.weights - W[valid]).max(axis=1)
    return out


def crossmap_clips(sculpts_path, clip_weights, threads=1, tol=TOL, max_iter=30, regularisation=REGULARISATION):
    """:func:`crossmap_weights` for many clips, all their frames in one MeshIK solve.

    One solve of all frames, not one a clip: MeshIK solves its frames in lanes of contiguous
    segments side by side (``chunk`` a thread), each frame starting from its predecessor's
    solution, so the lanes' batches stay full and the segments long (per clip, a clip's
    frames were cut into segments of a few frames). The clips are stacked in the order
    given; a frame after a clip boundary starts from its own NNLS weights or the previous
    clip's last solution moved, whichever has the lower energy.

    Parameters
    ----------
    sculpts_path : str or os.PathLike
        The character's sculpts NPZ (:func:`lipsync.sculpts.save_sculpts`).
    clip_weights : sequence of (T_c, K) float
        NNLS weights of each clip; rows of NaN mark invalid frames.
    threads : int
        MeshIK's threads (the kernels, solves and matrix products release the GIL).
    tol, max_iter, regularisation
        As for :func:`crossmap_weights`.

    Returns
    -------
    list of dict
        One :func:`crossmap_weights` result per clip, in the order given.
    """
    from lipsync.sculpts import load_sculpts

    sculpts = load_sculpts(sculpts_path)
    ik = build_meshik(sculpts)
    clip_weights = [np.asarray(W, dtype=float) for W in clip_weights]
    K = len(sculpts["sculpts"])
    for c, W in enumerate(clip_weights):
        if W.ndim != 2 or W.shape[1] != K:
            raise InputError(f"clip {c + 1}: weights have shape {W.shape}, the character has {K} sculpts",
                             sculpts_path)
    if not clip_weights:
        return []
    offsets = np.concatenate([[0], np.cumsum([len(W) for W in clip_weights])])
    both = crossmap_weights(ik, sculpts, np.concatenate(clip_weights), tol=tol, max_iter=max_iter,
                            threads=threads, regularisation=regularisation)
    return [{f: both[f][offsets[c]:offsets[c + 1]] for f in FIELDS} for c in range(len(clip_weights))]


def crossmap_table(times, result):
    """The cross-mapping TSV table (module docstring) as a pandas DataFrame."""
    import pandas as pd

    W = result["weights"]
    table = {"frame": np.arange(len(W)), "time": np.asarray(times, dtype=float),
             "valid": result["valid"].astype(int)}
    table.update({f"w_{i}": W[:, i] for i in range(W.shape[1])})
    table.update(iterations=result["iterations"], control_error=result["control_error"],
                 nnls_change=result["nnls_change"])
    return pd.DataFrame(table)


def crossmap_summary(results, mouth_width):
    """Metrics over all clips: iterations, control residual, change from NNLS.

    Parameters
    ----------
    results : list of dict
        :func:`crossmap_weights` outputs.
    mouth_width : float
        The character's mouth width (mesh units), to express residuals relatively.
    """
    valid = np.concatenate([r["valid"] for r in results])
    its = np.concatenate([r["iterations"] for r in results])[valid]
    err = np.concatenate([r["control_error"] for r in results])[valid]
    change = np.concatenate([r["nnls_change"] for r in results])[valid]
    return {
        "frames": int(valid.sum()),
        "median_iterations": float(np.median(its)),
        "control_error_median": float(np.median(err)),
        "control_error_p95": float(np.percentile(err, 95)),
        "control_error_median_rel_mouth": float(np.median(err) / mouth_width),
        "control_error_p95_rel_mouth": float(np.percentile(err, 95) / mouth_width),
        "median_nnls_change": float(np.median(change)),
        "mouth_width": float(mouth_width),
    }


def mouth_width(sculpts_file):
    """Distance between the character's mouth corners on the neutral sculpt (mesh units).

    The corners are iBUG-68 points 48 and 54 of the character's landmarks; without
    landmarks, the two control vertices farthest apart left to right.
    """
    neutral = sculpts_file["sculpts"][int(sculpts_file["neutral_index"])]
    landmarks = sculpts_file["landmarks"]
    if len(landmarks) == 68:
        return float(np.linalg.norm(neutral[landmarks[48]] - neutral[landmarks[54]]))
    xs = neutral[sculpts_file["controls"], 0]
    return float(xs.max() - xs.min())


FIELDS = ("weights", "valid", "iterations", "control_error", "nnls_change")


def save_crossmap(path, clips, times, results):
    """Write the cross-mapping NPZ (module docstring) atomically.

    Parameters
    ----------
    clips : sequence of str
    times : sequence of (T_c,) float
        Frame times of each clip (s).
    results : sequence of dict
        :func:`crossmap_weights` of each clip.
    """
    from lipsync.atomic import save_npz

    offsets = np.concatenate([[0], np.cumsum([len(t) for t in times])])
    arrays = {f: np.concatenate([r[f] for r in results]) for f in FIELDS}
    save_npz(path, clips=np.asarray(list(clips), dtype=str), offsets=offsets,
             time=np.concatenate([np.asarray(t, dtype=float) for t in times]), **arrays)


def load_crossmap(path):
    """Read a cross-mapping NPZ: dict clip -> dict of ``time`` and :data:`FIELDS` arrays.

    Raises
    ------
    InputError
        Unreadable file or missing fields.
    """
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in ("clips", "offsets", "time", *FIELDS)}
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"not a readable cross-mapping file: {exc}", path) from exc
    out = {}
    for c, clip in enumerate(data["clips"]):
        rows = slice(data["offsets"][c], data["offsets"][c + 1])
        out[str(clip)] = {k: data[k][rows] for k in ("time", *FIELDS)}
    return out
