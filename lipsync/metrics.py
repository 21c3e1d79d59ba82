"""Metrics of a predicted mouth against the tracked video.

All functions take plain arrays. Weights are (T, K) per frame; landmarks are the
head-pose-free canonical landmarks (T, 478, 3) in canonical centimetres
(:mod:`lipsync.tracking`); frames with NaN (invalid tracking) are left out.

``weight_rmse``
    Root mean square difference of predicted and real weights over frames and dimensions.
``lip_vertex_error`` (``lve_mm2`` in the tables)
    Lip vertex error (FaceFormer, CodeTalker): per frame the largest squared distance over
    the lip landmarks (or a character's lip vertices) between prediction and truth,
    averaged over frames.
``landmark_error``
    Mean Euclidean distance of reconstructed and tracked mouth-and-jaw landmarks, divided by
    the clip's inter-ocular distance (outer eye corners), unitless.
``opening_correlation``
    Pearson correlation over time of the inner-lip opening
    (:func:`lipsync.landmarks.mouth_opening`) of prediction and truth.
``bilabial_closure``
    Over /p b m/ phones, the share in which the predicted lips close among those in which
    the tracked lips close (:func:`closed_phones`: inner-lip opening below
    :data:`CLOSED_FRACTION` of the mouth width in the phone's narrowest frame).
``lip_weight_metric``
    Not a score: the (K, K) matrix that turns a weight difference into the mean squared
    lip-landmark distance, the loss of the sequence model.
``roughness`` (the ``smoothness`` ratio in the tables)
    Mean absolute second difference of the opening curve; the ratio predicted / tracked is
    1 for a mouth as lively as the actor's, ≪ 1 over-smoothed, ≫ 1 jittery.

Reconstruction (:func:`reconstruct_landmarks`, the cross-mapping convention of
:func:`lipsync.sculpts.control_targets`): landmarks of a frame with weights w are
``L_n + Σ_k w_k (L_k − L_n)`` with ``L_k`` the key-shapes' canonical landmarks and ``n`` the
neutral key-shape, i.e. a shortfall ``1 − Σw`` goes to the neutral face. Without a neutral
index the plain sum ``Σ_k w_k L_k`` (the paper's formula) is used.
"""

import numpy as np

from lipsync.errors import InputError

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


def lip_weight_metric(keyshape_canonical, lip_ids, neutral_index=None, mm_per_unit=10.0):
    """The (K, K) metric G under which weight differences read as lip-landmark distances.

    For two blends w and v of the key-shapes (:func:`reconstruct_landmarks`),
    (w − v) G (w − v)ᵀ is the mean over the lip landmarks of their squared distance, in mm².
    The sequence model minimises it (:mod:`lipsync.models.sequence`).

    Parameters
    ----------
    keyshape_canonical : ndarray, (K, 478, 3)
        Canonical landmarks of the key-shapes (cm).
    lip_ids : array_like of int
        The lip landmarks (e.g. :data:`lipsync.landmarks.LIPS`).
    neutral_index : int, optional
        Neutral key-shape (differences from it; the plain sum if None).
    mm_per_unit : float
        Millimetres per landmark unit.

    Returns
    -------
    ndarray, (K, K)
        Symmetric positive semi-definite.
    """
    L = np.asarray(keyshape_canonical, dtype=float)
    ids = np.asarray(lip_ids, dtype=int)
    if L.ndim != 3 or not len(ids):
        raise InputError(f"key-shape landmarks {L.shape} and {len(ids)} lip ids make no metric")
    L = L[:, ids]
    D = (L if neutral_index is None else L - L[int(neutral_index)]).reshape(len(L), -1)
    return float(mm_per_unit) ** 2 * (D @ D.T) / len(ids)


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
