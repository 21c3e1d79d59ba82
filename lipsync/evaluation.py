"""Held-out evaluation of synthesized weight trajectories against the video, and baselines.

A held-out clip has its phone timings, its frames' timestamps, the "real" weights of its
frames (MeshIK cross-mapped weights, or NNLS key-shape weights for the performer) and its
tracked, head-pose-free landmarks. A method predicts a (T, K) weight trajectory from the
phones alone; the metrics compare it with the clip:

``weight_rmse``
    Root mean square difference of predicted and real weights over frames and dimensions.
``lve_mm2``
    Lip vertex error (FaceFormer, CodeTalker): per frame the largest squared distance over
    the lip landmarks between the reconstructed and the tracked face, averaged over frames.
    Canonical cm are turned into mm², so numbers read like the literature's (not comparable
    across datasets: these are 2D+depth mediapipe landmarks of a 9 cm inter-ocular face).
``landmark_error``
    Mean Euclidean distance of reconstructed and tracked mouth-and-jaw landmarks, divided by
    the clip's inter-ocular distance (outer eye corners), unitless.
``opening_corr``
    Pearson correlation over time of the inner-lip opening (:func:`lipsync.landmarks.mouth_opening`)
    of the reconstructed face and of the tracked face.

Reconstruction (the cross-mapping convention of :func:`lipsync.sculpts.control_targets`):
landmarks of a frame with weights w are ``L_n + Σ_k w_k (L_k − L_n)`` with ``L_k`` the
key-shapes' canonical landmarks and ``n`` the neutral key-shape, i.e. the shortfall ``1 − Σw``
of the (non-normalised) NNLS weights goes to the neutral face. Without a neutral index the
plain sum ``Σ_k w_k L_k`` (the paper's formula) is used.

Methods (:data:`METHODS`):

``synthesis``
    :func:`lipsync.synthesis.synthesize_trajectory` (Eq. 2) at the clip's own frame rate.
``synthesis_raw``
    A diagnostic: the synthesis without dividing each frame by its sum
    (:func:`lipsync.synthesis.synthesize_trajectory` with ``sum_to_one=False``). With
    sparse non-negative key-shape weights the per-dimension precisions of Eq. 2 pull every
    dimension towards its lowest-variance (often zero-weight) phone near phone boundaries,
    so the raw weights sum to less than one there and the shortfall goes to the (closed)
    neutral face; this row shows what the normalisation buys.
``step``
    The phone's mean held over each phone (:func:`baseline_step`).
``linear``
    Linear interpolation between phone means placed at the phone centres (:func:`baseline_linear`).
``closed``
    A closed mouth throughout: the neutral key-shape (one-hot), or the ``sil`` mean.
``measured``
    The clip's real weights themselves: the floor set by the key-shapes and reconstruction
    (not a prediction; its ``weight_rmse`` is 0).

Frame times: trajectories are made at the clip's frame rate (GRID: 25 fps) on the grid
``t / fps`` and read at the clip's frame timestamps by linear interpolation
(:func:`resample_trajectory`), so they are compared with the frames shown at those times.
Frames with NaN in the real weights or tracked landmarks (invalid tracking) are left out of
every metric. A constant prediction (``closed``) has no opening correlation (NaN).
"""

from dataclasses import dataclass

import numpy as np

from lipsync.errors import InputError

METHODS = ("synthesis", "synthesis_raw", "linear", "step", "closed", "measured")
METRICS = ("weight_rmse", "lve_mm2", "landmark_error", "opening_corr")
_CM2_TO_MM2 = 100.0


# ----------------------------------------------------------------------------- metrics
def _pair(pred, true, ndim, what):
    pred, true = np.asarray(pred, dtype=float), np.asarray(true, dtype=float)
    if pred.shape != true.shape or pred.ndim != ndim:
        raise InputError(f"{what}: predicted {pred.shape} and real {true.shape} must be equal {ndim}-D shapes")
    return pred, true


def _finite_rows(*arrays):
    ok = np.ones(len(arrays[0]), dtype=bool)
    for a in arrays:
        ok &= np.isfinite(a.reshape(len(a), -1)).all(axis=1)
    return ok


def weight_rmse(pred, true):
    """Root mean square weight difference over the frames where both are finite.

    Parameters
    ----------
    pred, true : ndarray, (T, K)

    Returns
    -------
    float
        NaN if no frame is finite in both.
    """
    pred, true = _pair(pred, true, 2, "weight_rmse")
    ok = _finite_rows(pred, true)
    return float(np.sqrt(np.mean((pred[ok] - true[ok]) ** 2))) if ok.any() else float("nan")


def lip_vertex_error(pred_points, true_points, lip_ids=None):
    """Lip vertex error: mean over frames of the largest squared lip-vertex distance.

    Parameters
    ----------
    pred_points, true_points : ndarray, (T, n, 3)
        Points in the same frame and units.
    lip_ids : array_like of int, optional
        Rows of the lip vertices; all points if omitted.

    Returns
    -------
    float
        In squared units of the points; NaN if no frame is finite in both.
    """
    pred, true = _pair(pred_points, true_points, 3, "lip_vertex_error")
    if lip_ids is not None:
        ids = np.asarray(lip_ids, dtype=int)
        pred, true = pred[:, ids], true[:, ids]
    ok = _finite_rows(pred, true)
    if not ok.any():
        return float("nan")
    return float(np.mean(np.max(np.sum((pred[ok] - true[ok]) ** 2, axis=2), axis=1)))


def reconstruct_landmarks(weights, keyshape_canonical, ids=None, neutral_index=None):
    """Landmarks of weighted key-shape blends (module docstring, Reconstruction).

    Parameters
    ----------
    weights : ndarray, (T, K)
    keyshape_canonical : ndarray, (K, 478, 3)
        Canonical landmarks of the key-shapes.
    ids : array_like of int, optional
        Landmarks to reconstruct (all if omitted).
    neutral_index : int, optional
        Neutral key-shape: blend displacements from it; plain sum if None.

    Returns
    -------
    ndarray, (T, n, 3)
    """
    weights = np.asarray(weights, dtype=float)
    L = np.asarray(keyshape_canonical, dtype=float)
    if weights.ndim != 2 or L.ndim != 3 or L.shape[0] != weights.shape[1]:
        raise InputError(f"weights {weights.shape} do not match key-shape landmarks {L.shape}")
    if ids is not None:
        L = L[:, np.asarray(ids, dtype=int)]
    if neutral_index is None:
        return np.einsum("tk,knd->tnd", weights, L)
    base = L[int(neutral_index)]
    return base + np.einsum("tk,knd->tnd", weights, L - base)


def landmark_error(pred_w, keyshape_canonical, tracked_canonical, ids, interocular, neutral_index=None):
    """Mean landmark distance of reconstructed vs tracked faces over the inter-ocular distance.

    Parameters
    ----------
    pred_w : ndarray, (T, K)
    keyshape_canonical : ndarray, (K, 478, 3)
    tracked_canonical : ndarray, (T, 478, 3)
        The clip's head-pose-free landmarks (NaN for invalid frames, which are skipped).
    ids : array_like of int
        Landmarks compared (e.g. :data:`lipsync.landmarks.MOUTH_AND_JAW`).
    interocular : float
        Outer-eye-corner distance of the clip, same units as the landmarks.
    neutral_index : int, optional
        See :func:`reconstruct_landmarks`.

    Returns
    -------
    float
        Unitless; NaN if no frame is finite.
    """
    ids = np.asarray(ids, dtype=int)
    pred = reconstruct_landmarks(pred_w, keyshape_canonical, ids, neutral_index)
    true = np.asarray(tracked_canonical, dtype=float)[:, ids]
    pred, true = _pair(pred, true, 3, "landmark_error")
    if not float(interocular) > 0:
        raise InputError(f"inter-ocular distance must be positive, got {interocular}")
    ok = _finite_rows(pred, true)
    if not ok.any():
        return float("nan")
    return float(np.mean(np.linalg.norm(pred[ok] - true[ok], axis=2)) / float(interocular))


def opening_correlation(pred_opening, true_opening):
    """Pearson correlation of two mouth-opening curves over the frames finite in both.

    Parameters
    ----------
    pred_opening, true_opening : ndarray, (T,)

    Returns
    -------
    float
        In [-1, 1]; NaN if fewer than 2 frames or either curve is constant.
    """
    pred, true = _pair(pred_opening, true_opening, 1, "opening_correlation")
    ok = np.isfinite(pred) & np.isfinite(true)
    pred, true = pred[ok], true[ok]
    if pred.size < 2:
        return float("nan")
    dp, dt = pred - pred.mean(), true - true.mean()
    # a constant curve (up to rounding) has no correlation with anything
    if np.abs(dp).max() <= 1e-9 * max(np.abs(pred).max(), 1e-300) or \
            np.abs(dt).max() <= 1e-9 * max(np.abs(true).max(), 1e-300):
        return float("nan")
    return float(np.clip(np.sum(dp * dt) / np.sqrt(np.sum(dp**2) * np.sum(dt**2)), -1.0, 1.0))


BILABIALS = ("p", "b", "m")
#: Lips count as closed below this inner-lip opening, as a fraction of the mouth width
#: (about 2.5 mm on a 5 cm mouth). Tracked GRID s1 frames: the narrowest frame of 94 % of
#: /p b m/ phones is below it, of 26 % of vowels.
CLOSED_FRACTION = 0.05


def closed_phones(opening_ratio, times, phones, labels=BILABIALS, closed_fraction=CLOSED_FRACTION):
    """Whether the lips close during each phone of ``labels``.

    Parameters
    ----------
    opening_ratio : ndarray, (T,)
        Inner-lip opening over mouth width at each frame (NaN: unknown).
    times : ndarray, (T,)
        Frame times (s).
    phones : sequence of (start_s, end_s, label)
    labels : sequence of str
        The phones looked at.
    closed_fraction : float
        Closed below this ratio.

    Returns
    -------
    ndarray of float, (n,)
        For each phone of ``labels`` in order: 1.0 if the narrowest of its frames (those
        whose time lies in ``[start, end)``, or the frame nearest its middle if none does) is
        below ``closed_fraction``, 0.0 if not, NaN if those frames are all unknown.
    """
    ratio = np.asarray(opening_ratio, dtype=float)
    times = np.asarray(times, dtype=float)
    out = []
    for start, end, label in phones:
        if label not in labels:
            continue
        idx = np.flatnonzero((times >= start) & (times < end))
        if idx.size == 0:
            idx = np.array([int(np.argmin(np.abs(times - 0.5 * (start + end))))])
        r = ratio[idx]
        out.append(float(np.nanmin(r) < closed_fraction) if np.isfinite(r).any() else np.nan)
    return np.asarray(out, dtype=float)


def bilabial_closure(pred_closed, true_closed):
    """Share of the bilabials the tracked lips close in which the predicted lips close too.

    Parameters
    ----------
    pred_closed, true_closed : ndarray, (n,)
        :func:`closed_phones` of the prediction and of the tracked face, same phones.

    Returns
    -------
    float
        NaN if the tracked lips close in none of them.
    """
    pred, true = _pair(pred_closed, true_closed, 1, "bilabial_closure")
    ok = np.isfinite(pred) & (true == 1.0)
    return float(np.mean(pred[ok] == 1.0)) if ok.any() else float("nan")


def roughness(opening):
    """Mean absolute second difference of an opening curve over consecutive known frames.

    Parameters
    ----------
    opening : ndarray, (T,)

    Returns
    -------
    (total, count) : (float, int)
        Sum of |o[t+1] − 2 o[t] + o[t−1]| over triples of finite values, and their number, so
        that clips are pooled by summing both.
    """
    o = np.asarray(opening, dtype=float)
    if o.size < 3:
        return 0.0, 0
    d2 = o[2:] - 2.0 * o[1:-1] + o[:-2]
    ok = np.isfinite(d2)
    return float(np.abs(d2[ok]).sum()), int(ok.sum())


# ----------------------------------------------------------------------------- baselines
def _n_frames(phones, fps, n_frames, source=None):
    from lipsync.synthesis import n_frames_for, phone_intervals

    bounds, labels = phone_intervals(phones, source)
    return bounds, labels, (n_frames_for(bounds, fps) if n_frames is None else int(n_frames))


def baseline_closed(n_frames, neutral_w):
    """The same (closed-mouth) weights in every frame.

    Parameters
    ----------
    n_frames : int
    neutral_w : array_like, (K,)

    Returns
    -------
    ndarray, (n_frames, K)
    """
    neutral_w = np.asarray(neutral_w, dtype=float)
    if neutral_w.ndim != 1:
        raise InputError(f"neutral weights must have shape (K,), got {neutral_w.shape}")
    return np.tile(neutral_w, (int(n_frames), 1))


def baseline_step(phones, model, fps, n_frames=None, source=None):
    """Each frame gets the mean of the phone at its time t / fps (silence after the last).

    Parameters
    ----------
    phones : sequence of (start_s, end_s, phone), or an Alignment
    model : lipsync.phonemes.PhonemeModel
    fps : float
    n_frames : int, optional
        Default ceil(end × fps).

    Returns
    -------
    ndarray, (T, K)
    """
    from lipsync.synthesis import frame_phones

    _, _, n_frames = _n_frames(phones, fps, n_frames, source)
    means, _ = model.mean_var(frame_phones(phones, fps, n_frames, source), source)
    return means


def baseline_linear(phones, model, fps, n_frames=None, source=None):
    """Phone means at the phone centres, linearly interpolated at the frame times t / fps.

    Before the first centre and after the last the nearest mean is held (time past the last
    phone is silence, as in synthesis).

    Parameters
    ----------
    phones : sequence of (start_s, end_s, phone), or an Alignment
    model : lipsync.phonemes.PhonemeModel
    fps : float
    n_frames : int, optional

    Returns
    -------
    ndarray, (T, K)
    """
    from lipsync.arpabet import SILENCE

    bounds, labels, n_frames = _n_frames(phones, fps, n_frames, source)
    times = np.arange(n_frames) / float(fps)
    if times[-1] > bounds[-1]:
        bounds = np.append(bounds, times[-1] + 0.5 / fps)
        labels = labels + [SILENCE]
    means, _ = model.mean_var(labels, source)
    centres = 0.5 * (bounds[:-1] + bounds[1:])
    return np.stack([np.interp(times, centres, means[:, k]) for k in range(means.shape[1])], axis=1)


def resample_trajectory(trajectory, fps, times):
    """Values of a trajectory sampled at t / fps, read at other times (linear interpolation).

    Parameters
    ----------
    trajectory : ndarray, (T, K)
    fps : float
    times : ndarray, (n,)
        Seconds; held at the ends outside [0, (T-1)/fps].

    Returns
    -------
    ndarray, (n, K)
    """
    trajectory = np.asarray(trajectory, dtype=float)
    grid = np.arange(len(trajectory)) / float(fps)
    times = np.asarray(times, dtype=float)
    if len(grid) == len(times) and np.allclose(grid, times, atol=1e-6, rtol=0):
        return trajectory
    return np.stack([np.interp(times, grid, trajectory[:, k]) for k in range(trajectory.shape[1])], axis=1)


# ----------------------------------------------------------------------------- evaluation
@dataclass
class EvalClip:
    """One held-out clip.

    Attributes
    ----------
    clip : str
    phones : list of (start_s, end_s, phone)
    times : ndarray, (T,)
        Frame timestamps, s.
    fps : float
        The clip's frame rate.
    weights : ndarray, (T, K) or None
        Real weights (NaN rows for invalid frames).
    canonical : ndarray, (T, 478, 3) or None
        Tracked head-pose-free landmarks (NaN rows for invalid frames).
    interocular : float or None
        Outer-eye-corner distance of the clip (units of ``canonical``).
    """

    clip: str
    phones: list
    times: np.ndarray
    fps: float
    weights: np.ndarray | None = None
    canonical: np.ndarray | None = None
    interocular: float | None = None


def predict(method, clip, model, neutral_w=None, lam=None, **synth_kwargs):
    """A method's (T, K) weights at the clip's frame times (module docstring, Methods)."""
    from lipsync.synthesis import DEFAULT_LAMBDA, synthesize_trajectory

    times = np.asarray(clip.times, dtype=float)
    if method == "measured":
        if clip.weights is None:
            raise InputError("method 'measured' needs the clip's real weights", clip.clip)
        return np.asarray(clip.weights, dtype=float)
    n = max(1, int(np.ceil(times.max() * clip.fps + 1e-6)) + 1)
    if method in ("synthesis", "synthesis_raw"):
        lam = DEFAULT_LAMBDA if lam is None else lam
        traj = synthesize_trajectory(clip.phones, model, fps=clip.fps, lam=lam, n_frames=n,
                                     source=clip.clip, sum_to_one=method == "synthesis", **synth_kwargs)
    elif method == "step":
        traj = baseline_step(clip.phones, model, clip.fps, n, clip.clip)
    elif method == "linear":
        traj = baseline_linear(clip.phones, model, clip.fps, n, clip.clip)
    elif method == "closed":
        if neutral_w is None:
            neutral_w = model.mean_var(["sil"])[0][0]
        traj = baseline_closed(n, neutral_w)
    else:
        raise InputError(f"unknown method {method!r}; known: {', '.join(METHODS)}")
    return resample_trajectory(traj, clip.fps, times)


def evaluate_clips(clips, model, *, methods=METHODS, keyshape_canonical=None, neutral_index=None,
                   lam=None, per_clip=False, **synth_kwargs):
    """All metrics of all methods on held-out clips.

    Parameters
    ----------
    clips : sequence of EvalClip
    model : lipsync.phonemes.PhonemeModel
        Fitted on the training clips only.
    methods : sequence of str
        From :data:`METHODS`; ``measured`` is skipped for clips without real weights.
    keyshape_canonical : ndarray, (K, 478, 3), optional
        Needed for the landmark metrics (``lve_mm2``, ``landmark_error``, ``opening_corr``),
        which are NaN without it or without the clip's tracked landmarks.
    neutral_index : int, optional
        Neutral key-shape: the reconstruction convention and the ``closed`` baseline
        (one-hot); without it, plain sums and the ``sil`` mean.
    lam : float, optional
        λ of the synthesis (default :data:`lipsync.synthesis.DEFAULT_LAMBDA`).
    per_clip : bool
        Return one row per (clip, method) instead of the means.
    **synth_kwargs
        ``order``, ``duration_weight``, ``ref_duration`` of the synthesis.

    Returns
    -------
    pandas.DataFrame
        Index ``method`` (in the order given), columns :data:`METRICS`: the mean over clips
        of each per-clip metric (NaNs skipped), and ``clips``, the number of clips. With
        ``per_clip``, one row per clip and method: columns ``clip``, ``method``, the metrics.
    """
    import pandas as pd

    from lipsync import landmarks as lm

    if not clips:
        raise InputError("no clips to evaluate")
    K = model.means_.shape[1]
    neutral_w = None
    if neutral_index is not None:
        neutral_w = np.zeros(K)
        neutral_w[int(neutral_index)] = 1.0
    rows = []
    for clip in clips:
        for method in methods:
            if method == "measured" and clip.weights is None:
                continue
            pred = predict(method, clip, model, neutral_w, lam, **synth_kwargs)
            row = {"clip": clip.clip, "method": method}
            row["weight_rmse"] = (weight_rmse(pred, clip.weights) if clip.weights is not None
                                  else float("nan"))
            if keyshape_canonical is not None and clip.canonical is not None:
                recon = reconstruct_landmarks(pred, keyshape_canonical, None, neutral_index)
                tracked = np.asarray(clip.canonical, dtype=float)
                row["lve_mm2"] = _CM2_TO_MM2 * lip_vertex_error(recon, tracked, lm.LIPS)
                row["landmark_error"] = landmark_error(pred, keyshape_canonical, tracked,
                                                       lm.MOUTH_AND_JAW, clip.interocular, neutral_index)
                row["opening_corr"] = opening_correlation(lm.mouth_opening(recon), lm.mouth_opening(tracked))
            else:
                row.update({m: float("nan") for m in METRICS[1:]})
            rows.append(row)
    table = pd.DataFrame(rows, columns=["clip", "method", *METRICS])
    if per_clip:
        return table
    summary = table.groupby("method", sort=False)[list(METRICS)].mean()
    summary["clips"] = table.groupby("method", sort=False)["clip"].nunique()
    return summary


def evaluation_markdown(df, digits=4):
    """A Markdown table of :func:`evaluate_clips` means; NaN shows as ``n/a``.

    Parameters
    ----------
    df : pandas.DataFrame
        Index ``method``, metric columns.
    digits : int
        Significant digits.

    Returns
    -------
    str
    """
    columns = list(df.columns)
    lines = ["| method | " + " | ".join(columns) + " |", "|---|" + "---:|" * len(columns)]
    for method, row in df.iterrows():
        cells = []
        for c in columns:
            v = row[c]
            if c == "clips":
                cells.append(str(int(v)))
            elif v is None or not np.isfinite(v):
                cells.append("n/a")
            else:
                cells.append(f"{v:.{digits}g}")
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def character_lip_error(ik, clips, model, lip_ids, *, methods=METHODS, neutral_index=None, lam=None,
                        mm_per_unit=10.0, **synth_kwargs):
    """Lip vertex error on the character's mesh, per method (mean over clips).

    Each method's weights and the clip's real (cross-mapped) weights are both turned into
    meshes by the nonlinear blend (:meth:`lipsync.meshik.MeshIK.blend`), and compared on
    the character's lip vertices (:func:`lip_vertex_error`).

    Parameters
    ----------
    ik : lipsync.meshik.MeshIK
        The character's sculpts.
    clips : sequence of EvalClip
        With ``weights`` (the real weights; frames with NaN are skipped).
    model : lipsync.phonemes.PhonemeModel
    lip_ids : array_like of int
        The character's lip vertices (e.g. iBUG-68 points 48-67).
    mm_per_unit : float
        Millimetres per mesh unit (10 for a mesh in cm); the result is in mm².

    Returns
    -------
    dict
        method -> mean lip vertex error in mm².
    """
    K = model.means_.shape[1]
    neutral_w = None
    if neutral_index is not None:
        neutral_w = np.zeros(K)
        neutral_w[int(neutral_index)] = 1.0
    errors = {m: [] for m in methods}
    for clip in clips:
        ok = np.isfinite(clip.weights).all(axis=1)
        if not ok.any():
            continue
        true_points = ik.blend(clip.weights[ok])
        for method in methods:
            pred = predict(method, clip, model, neutral_w, lam, **synth_kwargs)[ok]
            errors[method].append(lip_vertex_error(ik.blend(pred), true_points, lip_ids) * mm_per_unit**2)
    return {m: float(np.mean(e)) if e else float("nan") for m, e in errors.items()}


def held_out(clips, every=10):
    """The held-out clips: every ``every``-th clip id in sorted order, starting with the first.

    A fixed rule (GRID s1's 200 clips: 20 held out, 180 for training) that does not depend
    on the order of the sheet.
    """
    return [c for i, c in enumerate(sorted(clips)) if i % int(every) == 0]
