"""Post-filters of a regression's trajectory: its spread, and the closure of the lips at bilabials.

A regression to the mean predicts the conditional mean of each frame: the mouth it animates
opens and closes less than the actor's. Two learned corrections, applied after the
regression's smoothing and before the weights are made non-negative and summing to one:

- **Variance scaling** (:func:`spread_scale`, :func:`scale_spread`): each weight's deviation
  from the training mean is scaled so that its spread over the training clips' cross-validated
  predictions matches the real weights' spread about the same mean, after the global-variance
  post-filter of statistical speech synthesis (Toda & Tokuda 2007), here with one factor per
  key-shape weight.
- **Bilabial closure** (:func:`closed_pose`, :func:`closure_gate`, :func:`close_lips`): over
  each /p b m/ phone the weights are blended toward the mean weights of the training frames at
  the middle of a bilabial (the closed pose), with a gate that is 0 at the phone's edges,
  rises over its first and last tenth and is ``strength`` in between. The lips of a speaker
  close for every /p b m/; a per-frame regression averages that closure with the open
  neighbours and loses it.

Times here are the sound's: the model's offset is applied before (:mod:`lipsync.models.base`).
"""

import numpy as np

from lipsync.errors import InputError
from lipsync.metrics import BILABIALS


def spread_scale(real, predicted, mean):
    """Per-weight factor that matches the predictions' spread about ``mean`` to the real one.

    Parameters
    ----------
    real, predicted : sequence of (T_c, K) float
        Real weights (NaN rows: invalid frames) and cross-validated predictions, per clip.
    mean : (K,) float
        The centre (the training mean of the real weights).

    Returns
    -------
    ndarray, (K,)
        sqrt(Σ (real − mean)² / Σ (predicted − mean)²) over the valid frames of all clips;
        1 where the predictions do not spread at all.
    """
    num = np.zeros(len(mean))
    den = np.zeros(len(mean))
    for w, p in zip(real, predicted):
        ok = np.isfinite(w).all(axis=1)
        num += ((w[ok] - mean) ** 2).sum(axis=0)
        den += ((p[ok] - mean) ** 2).sum(axis=0)
    return np.where(den > 1e-12 * max(num.max(), 1e-300), np.sqrt(num / np.maximum(den, 1e-300)), 1.0)


def scale_spread(W, mean, scale):
    """``mean + scale * (W - mean)``: (T, K) weights with their deviations scaled."""
    return mean + scale * (np.asarray(W, dtype=float) - mean)


#: Share of a bilabial at each edge over which the closure ramps up and down: the lips stay
#: closed over the rest, so that the closure survives resampling to another frame rate and a
#: line alignment that places the phone a frame early or late.
RAMP = 0.1


def closure_gate(phones, times, labels=BILABIALS, ramp=RAMP):
    """(T,) blend factor in [0, 1]: 1 over each phone of ``labels``, ramping at its edges.

    Parameters
    ----------
    phones : sequence of (start_s, end_s, label)
    times : ndarray, (T,)
        Frame times on the sound's clock (s).
    labels : sequence of str
    ramp : float in (0, 0.5]
        Share of the phone at each edge over which the gate rises from 0 to 1 (a raised
        cosine).

    Returns
    -------
    ndarray, (T,)
        0 outside the phones and at their edges, 1 between the ramps, the largest where two
        phones overlap; a phone with no frame inside it gets 1 at the frame nearest its
        middle.
    """
    times = np.asarray(times, dtype=float)
    gate = np.zeros(len(times))
    for start, end, label in phones:
        if label not in labels or not len(times):
            continue
        x = (times - start) / max(end - start, 1e-9)
        inside = (x > 0) & (x < 1)
        rise = np.clip(np.minimum(x, 1.0 - x) / ramp, 0.0, 1.0)
        bump = np.where(inside, 0.5 - 0.5 * np.cos(np.pi * rise), 0.0)
        if not inside.any():
            bump[int(np.argmin(np.abs(times - 0.5 * (start + end))))] = 1.0
        gate = np.maximum(gate, bump)
    return gate


def closed_pose(lines, targets, labels=BILABIALS):
    """Mean real weights of the training frames nearest the middle of each bilabial phone.

    Parameters
    ----------
    lines : sequence of Line
    targets : sequence of (times (T,), weights (T, K))
        Frame times on the sound's clock (s) and real weights (NaN rows: invalid).

    Returns
    -------
    ndarray, (K,) or None
        None when no bilabial of the training clips has a valid frame.
    """
    rows = []
    for line, (times, weights) in zip(lines, targets):
        if not len(times):
            continue
        for start, end, label in line.phones:
            if label in labels:
                i = int(np.argmin(np.abs(times - 0.5 * (start + end))))
                if np.isfinite(weights[i]).all():
                    rows.append(weights[i])
    return np.mean(rows, axis=0) if rows else None


def check_closure(strength):
    """Refuse a closure strength that is not a number in [0, 1] (a boolean included)."""
    if isinstance(strength, bool) or not (isinstance(strength, (int, float)) and 0 <= strength <= 1):
        raise InputError(f"closure must be a number in [0, 1], got {strength!r}")


def close_lips(W, phones, times, pose, strength):
    """Blend (T, K) weights toward ``pose`` over the bilabials by ``strength`` × :func:`closure_gate`."""
    if pose is None or strength <= 0:
        return W
    g = float(strength) * closure_gate(phones, times)
    return (1.0 - g)[:, None] * W + g[:, None] * np.asarray(pose, dtype=float)
