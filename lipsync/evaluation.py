"""Held-out evaluation of the mouth models against the video, beside three baselines.

A held-out clip (:class:`EvalClip`) is a training clip the models were not fitted on
(:func:`lipsync.training.split_clips`): its line (phones and audio), its frames' timestamps,
its real weights (the character's cross-mapped weights) and its tracked head-pose-free
landmarks. Every method predicts the clip's weights at its frame timestamps from the line
alone; :func:`score` compares them with the clip (metrics in :mod:`lipsync.metrics`).

Methods, in the order of the tables:

- every fitted model, by its kind (:mod:`lipsync.models`: ``context``, ``ezzat``);
- ``linear``: the phone means of the ``ezzat`` model placed at the phone centres and linearly
  interpolated (:func:`baseline_linear`);
- ``step``: the mean of the phone sounding at each frame (:func:`baseline_step`);
- ``closed``: a closed mouth throughout, the neutral key-shape (one-hot) or the ``sil`` mean;
- ``measured``: the clip's real weights themselves, the floor set by the key-shapes and the
  reconstruction (not a prediction).

The two phone-mean baselines use the ``ezzat`` model's Gaussians at its learned offset (they
are Eq. 2 with the trajectory replaced), so they need an ``ezzat`` model among the models.

Scores: ``weight_rmse``, ``lve_mm2``, ``landmark_error`` and ``opening_corr`` are computed per
clip and averaged over clips; ``bilabial_closure`` and ``smoothness`` (predicted over tracked
:func:`lipsync.metrics.roughness` of the opening) are pooled over all clips, since one clip
holds only a few bilabials. :func:`character_lip_error` adds the lip vertex error on the
character's mesh (both weight sets turned into meshes by MeshIK's nonlinear blend).
"""

from dataclasses import dataclass

import numpy as np

from lipsync.errors import InputError
from lipsync.trajectories import resample_trajectory

BASELINES = ("linear", "step", "closed", "measured")
METRICS = ("weight_rmse", "lve_mm2", "landmark_error", "opening_corr", "bilabial_closure", "smoothness")
_CM2_TO_MM2 = 100.0


@dataclass
class EvalClip:
    """One held-out clip.

    Attributes
    ----------
    clip : str
    line : lipsync.models.Line
        Its phones and audio.
    times : ndarray, (T,)
        Frame timestamps, s.
    weights : ndarray, (T, K) or None
        Real weights (NaN rows for invalid frames).
    canonical : ndarray, (T, 478, 3) or None
        Tracked head-pose-free landmarks (NaN rows for invalid frames).
    interocular : float or None
        Outer-eye-corner distance of the clip (units of ``canonical``).
    """

    clip: str
    line: object
    times: np.ndarray
    weights: np.ndarray | None = None
    canonical: np.ndarray | None = None
    interocular: float | None = None


def load_eval_clips(clips, crossmap, frames, textgrids, audio):
    """:class:`EvalClip` of each held-out clip.

    Parameters
    ----------
    clips : sequence of str
    crossmap : mapping
        :func:`lipsync.crossmap.load_crossmap` of the character.
    frames, textgrids, audio : mapping
        Clip id -> frame NPZ (:mod:`lipsync.tracking`), phone TextGrid, audio file.

    Returns
    -------
    list of EvalClip
        Clips without any valid frame are left out.
    """
    from lipsync.models import load_line
    from lipsync.tracking import load_frames
    from lipsync.training import clip_target

    out = []
    for clip in clips:
        times, weights = clip_target(crossmap, clip)
        if not np.isfinite(weights).all(axis=1).any():
            continue
        data = load_frames(frames[clip], fields=("valid", "canonical", "interocular"))
        canonical = np.asarray(data["canonical"], dtype=float).copy()
        canonical[~np.asarray(data["valid"], dtype=bool)] = np.nan
        out.append(EvalClip(clip, load_line(clip, textgrids[clip], audio[clip]), times, weights, canonical,
                            float(data["interocular"])))
    return out


# ----------------------------------------------------------------------------- baselines
def baseline_closed(n_frames, neutral_w):
    """The same (closed-mouth) weights in every frame: (n_frames, K)."""
    neutral_w = np.asarray(neutral_w, dtype=float)
    if neutral_w.ndim != 1:
        raise InputError(f"neutral weights must have shape (K,), got {neutral_w.shape}")
    return np.tile(neutral_w, (int(n_frames), 1))


def baseline_step(phones, phoneme_model, times):
    """Each frame gets the mean of the phone sounding at its time (silence outside the phones).

    Parameters
    ----------
    phones : sequence of (start_s, end_s, label)
    phoneme_model : lipsync.phonemes.PhonemeModel
    times : ndarray, (T,)

    Returns
    -------
    ndarray, (T, K)
    """
    from lipsync.phone_features import phone_labels_at

    return phoneme_model.mean_var(phone_labels_at(phones, times))[0]


def baseline_linear(phones, phoneme_model, times):
    """Phone means at the phone centres, linearly interpolated at ``times``.

    Gaps between phones, and the time before the first and after the last, are silence
    phones; outside the first and last centre the nearest mean is held.

    Returns
    -------
    ndarray, (T, K)
    """
    from lipsync.synthesis import phone_intervals

    times = np.asarray(times, dtype=float)
    bounds, labels = phone_intervals(phones)
    if times.size and times.max() > bounds[-1]:
        bounds = np.append(bounds, times.max() + 1e-3)
        labels = labels + ["sil"]
    means, _ = phoneme_model.mean_var(labels)
    centres = 0.5 * (bounds[:-1] + bounds[1:])
    return np.stack([np.interp(times, centres, means[:, k]) for k in range(means.shape[1])], axis=1)


# ----------------------------------------------------------------------------- evaluation
def methods_for(models):
    """The table's methods for a dict of models: their kinds, then :data:`BASELINES`."""
    return (*models, *(BASELINES if "ezzat" in models else ("closed", "measured")))


def predictions(clips, models, neutral_index=None):
    """Every method's weights for every clip.

    Parameters
    ----------
    clips : sequence of EvalClip
    models : dict
        Kind -> fitted :class:`lipsync.models.MouthModel`; an ``ezzat`` one enables the
        phone-mean baselines.
    neutral_index : int, optional
        The neutral key-shape (the ``closed`` baseline); the ``sil`` mean without it.

    Returns
    -------
    dict
        Method (:func:`methods_for`) -> list of (T_c, K) arrays, one per clip.
    """
    if not clips:
        raise InputError("no held-out clips to evaluate")
    if not models:
        raise InputError("no model to evaluate")
    out = {m: [] for m in methods_for(models)}
    ezzat = models.get("ezzat")
    K = next(iter(models.values())).n_weights_
    if neutral_index is not None:
        neutral = np.eye(K)[int(neutral_index)]
    elif ezzat is not None:
        neutral = ezzat.phoneme_model_.mean_var(["sil"])[0][0]
    else:
        raise InputError("the closed baseline needs a neutral key-shape or an ezzat model")
    for clip in clips:
        for kind, model in models.items():
            out[kind].append(model.predict(clip.line, clip.times))
        if ezzat is not None:
            shifted = clip.times - ezzat.offset_
            out["linear"].append(baseline_linear(clip.line.phones, ezzat.phoneme_model_, shifted))
            out["step"].append(baseline_step(clip.line.phones, ezzat.phoneme_model_, shifted))
        out["closed"].append(baseline_closed(len(clip.times), neutral))
        out["measured"].append(np.asarray(clip.weights, dtype=float))
    return out


def score(clips, predicted, keyshape_canonical=None, neutral_index=None):
    """All metrics of all methods (module docstring, Scores).

    Parameters
    ----------
    clips : sequence of EvalClip
    predicted : dict
        Method -> list of (T_c, K) weights, one per clip (:func:`predictions`).
    keyshape_canonical : ndarray, (K, 478, 3), optional
        The key-shapes' canonical landmarks: needed for every metric but ``weight_rmse``.
    neutral_index : int, optional
        See :func:`lipsync.metrics.reconstruct_landmarks`.

    Returns
    -------
    pandas.DataFrame
        Index ``method`` (in the order of ``predicted``), columns :data:`METRICS` and
        ``clips``; NaN where a metric cannot be computed.
    """
    import pandas as pd

    from lipsync import landmarks as lm
    from lipsync import metrics as mt

    rows = []
    for method, preds in predicted.items():
        if len(preds) != len(clips):
            raise InputError(f"method {method!r} has {len(preds)} predictions for {len(clips)} clips")
        per_clip = {m: [] for m in METRICS[:4]}
        closed_pred, closed_true = [], []
        rough_pred, rough_true = np.zeros(2), np.zeros(2)
        for clip, pred in zip(clips, preds):
            per_clip["weight_rmse"].append(mt.weight_rmse(pred, clip.weights) if clip.weights is not None
                                           else np.nan)
            if keyshape_canonical is None or clip.canonical is None:
                continue
            recon = mt.reconstruct_landmarks(pred, keyshape_canonical, None, neutral_index)
            tracked = clip.canonical
            per_clip["lve_mm2"].append(_CM2_TO_MM2 * mt.lip_vertex_error(recon, tracked, lm.LIPS))
            per_clip["landmark_error"].append(mt.landmark_error(pred, keyshape_canonical, tracked, lm.MOUTH_AND_JAW,
                                                                clip.interocular, neutral_index))
            o_pred, o_true = lm.mouth_opening(recon), lm.mouth_opening(tracked)
            per_clip["opening_corr"].append(mt.opening_correlation(o_pred, o_true))
            phones = clip.line.phones
            closed_pred.append(mt.closed_phones(o_pred / lm.mouth_width(recon), clip.times, phones))
            closed_true.append(mt.closed_phones(o_true / lm.mouth_width(tracked), clip.times, phones))
            rough_pred += mt.roughness(np.where(np.isfinite(o_true), o_pred, np.nan))
            rough_true += mt.roughness(o_true)
        row = {m: (float(np.nanmean(v)) if np.isfinite(v).any() else np.nan) for m, v in per_clip.items()}
        row["bilabial_closure"] = (mt.bilabial_closure(np.concatenate(closed_pred), np.concatenate(closed_true))
                                   if closed_pred else np.nan)
        row["smoothness"] = (float((rough_pred[0] / rough_pred[1]) / (rough_true[0] / rough_true[1]))
                             if rough_pred[1] > 0 and rough_true[0] > 0 else np.nan)
        if method == "closed":
            row["opening_corr"] = np.nan  # a constant opening has no correlation
        row["clips"] = len(clips)
        rows.append({"method": method, **row})
    return pd.DataFrame(rows).set_index("method")[[*METRICS, "clips"]]


def character_lip_error(ik, clips, predicted, lip_ids, mm_per_unit=10.0):
    """Lip vertex error on the character's mesh, per method (mean over clips, mm²).

    Each method's weights and the clip's real weights are both turned into meshes by the
    nonlinear blend (:meth:`lipsync.meshik.MeshIK.blend`) and compared on the character's lip
    vertices (:func:`lipsync.metrics.lip_vertex_error`); frames without real weights are
    skipped.

    Parameters
    ----------
    ik : lipsync.meshik.MeshIK
        The character's sculpts.
    clips : sequence of EvalClip
    predicted : dict
        Method -> list of (T_c, K) weights (:func:`predictions`).
    lip_ids : array_like of int
        The character's lip vertices (e.g. iBUG-68 points 48-67).
    mm_per_unit : float
        Millimetres per mesh unit (10 for a mesh in cm).

    Returns
    -------
    dict
        Method -> mean lip vertex error in mm² (0 for ``measured``).
    """
    from lipsync.metrics import lip_vertex_error

    errors = {m: [] for m in predicted}
    for c, clip in enumerate(clips):
        ok = np.isfinite(clip.weights).all(axis=1)
        if not ok.any():
            continue
        true_points = ik.blend(clip.weights[ok])
        for method, preds in predicted.items():
            points = true_points if method == "measured" else ik.blend(preds[c][ok])
            errors[method].append(lip_vertex_error(points, true_points, lip_ids) * mm_per_unit**2)
    return {m: float(np.mean(e)) if e else float("nan") for m, e in errors.items()}


def table_json(table):
    """A :func:`score` table as ``{method: {metric: value or None}}`` (JSON; NaN -> None)."""
    return {m: {k: (None if v is None or not np.isfinite(v) else float(v)) for k, v in row.items()}
            for m, row in table.to_dict(orient="index").items()}


def evaluation_markdown(df, digits=4):
    """A Markdown table of :func:`score`; NaN shows as ``n/a``.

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


def opening_curves(clip, predicted, keyshape_canonical, neutral_index=None):
    """The tracked and every method's inner-lip opening of one clip (canonical cm).

    Returns
    -------
    dict
        ``"tracked"`` and each method -> (T,) opening (NaN where the tracking is invalid).
    """
    from lipsync import landmarks as lm
    from lipsync.metrics import reconstruct_landmarks

    out = {"tracked": lm.mouth_opening(clip.canonical)}
    for method, pred in predicted.items():
        out[method] = lm.mouth_opening(reconstruct_landmarks(pred, keyshape_canonical, None, neutral_index))
    return out


def evaluate(clips, models, keyshape_canonical=None, neutral_index=None, ik=None, lip_ids=None, mm_per_unit=10.0):
    """The held-out evaluation of the evaluate rule, as a JSON-able dict.

    Parameters
    ----------
    clips : sequence of EvalClip
    models : dict
        Kind -> fitted model (an ``ezzat`` one for the phone-mean baselines).
    keyshape_canonical : ndarray, (K, 478, 3), optional
    neutral_index : int, optional
    ik : lipsync.meshik.MeshIK, optional
        The character's sculpts: adds ``character_lve_mm2`` (with ``lip_ids``).
    lip_ids : array_like of int, optional
    mm_per_unit : float

    Returns
    -------
    dict
        ``held_out_clips``, ``methods`` (:func:`table_json`), ``markdown``, ``models``
        (:func:`lipsync.models.describe` of each), and ``example``: the first clip's phones,
        frame times, the opening curves of the tracked face and every method
        (:func:`opening_curves`) and every method's weights, for the report's plots.
    """
    from lipsync.models import describe

    predicted = predictions(clips, models, neutral_index)
    table = score(clips, predicted, keyshape_canonical, neutral_index)
    if ik is not None and lip_ids is not None:
        lve = character_lip_error(ik, clips, predicted, lip_ids, mm_per_unit)
        table["character_lve_mm2"] = [lve[m] for m in table.index]
    first = {m: p[0] for m, p in predicted.items()}
    example = {"clip": clips[0].clip, "times": clips[0].times.tolist(),
               "phones": [list(p) for p in clips[0].line.phones],
               "weights": {m: np.nan_to_num(w).tolist() for m, w in first.items()}}
    if keyshape_canonical is not None and clips[0].canonical is not None:
        curves = opening_curves(clips[0], first, keyshape_canonical, neutral_index)
        example["opening"] = {m: [None if not np.isfinite(v) else float(v) for v in c] for m, c in curves.items()}
    return {"held_out_clips": [c.clip for c in clips], "methods": table_json(table),
            "markdown": evaluation_markdown(table), "models": {k: describe(m) for k, m in models.items()},
            "example": example}


def evaluate_lines(clips, trajectories, label, keyshape_canonical=None, neutral_index=None, ik=None, lip_ids=None,
                   mm_per_unit=10.0):
    """The workflow's own output for held-out lines (their trajectory files) against their clips.

    Parameters
    ----------
    clips : sequence of EvalClip
        The held-out clips that were animated as lines (the line id is the clip id).
    trajectories : sequence of (weights (T, K), fps)
        Each line's animated trajectory (:func:`lipsync.trajectories.read_trajectory`), in the
        order of ``clips``; read at the clip's frame times.
    label : str
        The method name in the table (e.g. ``"context (workflow)"``).

    Returns
    -------
    dict
        ``lines``, ``methods`` (the line method and ``measured``), ``markdown``.
    """
    predicted = {label: [resample_trajectory(w, fps, c.times) for c, (w, fps) in zip(clips, trajectories)],
                 "measured": [np.asarray(c.weights, dtype=float) for c in clips]}
    table = score(clips, predicted, keyshape_canonical, neutral_index)
    if ik is not None and lip_ids is not None:
        lve = character_lip_error(ik, clips, predicted, lip_ids, mm_per_unit)
        table["character_lve_mm2"] = [lve[m] for m in table.index]
    return {"lines": [c.clip for c in clips], "methods": table_json(table), "markdown": evaluation_markdown(table)}
