"""Blend fitting (Eq. 1): non-negative weights of the key-shapes for every frame.

For frame j with features ``f_j`` (D,) and key-shapes ``S`` (K, D) the weights are

    w_j = argmin_{w >= 0} || f_j - S^T w ||^2

(:func:`lipsync.nnls.nnls_weights`).

Errors are reported relative to the training set's spread:
``relative_error_j = ||f_j - S^T w_j|| / spread`` with ``spread`` the root mean squared
distance of the training features to their mean (``KeyShapes.feature_spread_``). 0 is a
perfect fit, 1 is as far as a typical frame is from the average frame.

Weights file (TSV, one per clip, :func:`save_weights` / :func:`load_weights`): columns
``frame`` (int, 0-based), ``time`` (s), ``w_0`` .. ``w_{K-1}``, ``residual`` (the L2
residual in feature units) and ``relative_error``. Frames that are not ``valid`` in the
frame record have NaN weights and residuals.
"""

from pathlib import Path

import numpy as np

from lipsync.errors import InputError
from lipsync.nnls import nnls_weights
from lipsync.tracking import load_frames


def fit_clip(frames, keyshapes, clip=None):
    """Eq. 1 weights of every frame of one clip.

    Parameters
    ----------
    frames : mapping or str or os.PathLike
        Frame record or frame NPZ path (``lipsync.tracking``).
    keyshapes : lipsync.keyshapes.KeyShapes
        Fitted (or loaded) key-shapes.
    clip : str, optional
        Clip id for error messages (default: the path).

    Returns
    -------
    pandas.DataFrame
        ``frame``, ``time``, ``w_0`` .. ``w_{K-1}``, ``residual``, ``relative_error``;
        NaN weights for invalid frames.

    Raises
    ------
    InputError
        The clip has no valid frame, or a valid frame has non-finite landmarks.
    """
    import pandas as pd

    if isinstance(frames, (str, Path)):
        clip = str(frames) if clip is None else clip
        frames = load_frames(frames, keyshapes.FRAME_FIELDS)
    clip = "clip" if clip is None else clip
    F, ok = keyshapes.transform(frames, clip)
    if not ok.any():
        raise InputError("no valid frame to fit", clip)
    W, residual = nnls_weights(F, keyshapes.keyshapes_)
    T = len(F)
    time = np.asarray(frames["time"], dtype=float) if "time" in frames else np.full(T, np.nan)
    table = {"frame": np.arange(T), "time": time}
    table.update({f"w_{i}": W[:, i] for i in range(W.shape[1])})
    table["residual"] = residual
    table["relative_error"] = residual / keyshapes.feature_spread_
    return pd.DataFrame(table)


def save_weights(path, table):
    """Write a :func:`fit_clip` table as TSV, atomically."""
    from lipsync.atomic import atomic_path

    with atomic_path(path) as tmp:
        table.to_csv(tmp, sep="\t", index=False, float_format="%.9g", na_rep="nan")


def load_weights(path):
    """Read a weights TSV; returns ``(table, W)`` with ``W`` (T, K) float."""
    import pandas as pd

    try:
        table = pd.read_csv(path, sep="\t")
    except (OSError, ValueError) as exc:
        raise InputError(f"not a readable weights TSV: {exc}", path) from exc
    cols = [c for c in table.columns if c.startswith("w_")]
    if not cols or "frame" not in table:
        raise InputError("weights TSV lacks frame / w_* columns", path)
    cols.sort(key=lambda c: int(c[2:]))
    return table, table[cols].to_numpy(float)


def fit_weights(frames_path, keyshapes, out_path, clip=None):
    """Whole ``fit_weights`` rule for one clip: weights TSV from a frame NPZ.

    Parameters
    ----------
    frames_path : str or os.PathLike
        The clip's frame NPZ.
    keyshapes : lipsync.keyshapes.KeyShapes
        Fitted (or loaded) key-shapes.
    out_path : str or os.PathLike
        Weights TSV (module docstring), written atomically.
    clip : str, optional
        Clip id for messages (default: the frame file's stem).

    Returns
    -------
    pandas.DataFrame
    """
    table = fit_clip(frames_path, keyshapes, clip=clip or Path(frames_path).stem)
    save_weights(out_path, table)
    return table
