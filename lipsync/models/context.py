"""A mouth model that reads the phone context and the sound around each frame (``context``).

Eq. 2 sees one phone at a time and nothing of the sound. This model regresses each frame's
key-shape weights from

- the **phone context** of a window of time around the frame, reaching into the future for
  anticipation (:func:`lipsync.phone_features.phone_context`: the phone at every
  ``phone_step`` from ``phone_window[0]`` to ``phone_window[1]`` seconds around the frame,
  as identity and phonetic features, and the frame's position inside its phone and the
  phone's duration; after Taylor et al. 2017 and Thangthai et al. 2016), and
- the **audio** of a window around the frame when the line has audio
  (:func:`lipsync.audio_features.log_mel`: log-mel bands and energy normalised per
  utterance, read every ``audio_step`` from ``audio_window[0]`` to ``audio_window[1]``).

The regressor is ridge regression on standardised features (one linear map from the
features to the K weights), followed by a Gaussian smoothing over time of standard
deviation ``smoothing`` seconds and two learned post-filters
(:mod:`lipsync.models.postfilter`): the deviations from the training mean are scaled to the
real weights' spread (``variance_scaling``; the factor is measured on the cross-validated
predictions of the training clips), and over every /p b m/ the weights are blended toward
the training clips' closed pose (``closure``). The output is then clipped at 0 and each
frame divided by its sum (:mod:`lipsync.models.base`).

Cross-validation over the training clips (folds by clip, :mod:`lipsync.models.base`) chooses
the ridge strength from ``alpha_grid`` (when ``alpha="auto"``), the smoothing from
``smoothing_grid`` (when ``"auto"``) and the offset from ``offset_grid`` (when ``"auto"``).
One fold fit costs one eigendecomposition of the standardised Gram matrix, after which every
α is a matrix product; ``cv_results_`` holds the whole table.

**Lines without audio.** A model with ``audio=True`` also fits, in the same pass, the
phone-only regression (the same Gram matrix restricted to the phone columns, its own α by
cross-validation); it predicts lines that carry no audio (``Line.audio is None``). Lines
with audio always use the audio.
"""

import numpy as np

from lipsync.errors import InputError
from lipsync.models.base import MouthModel, check_training, cv_rmse, fold_of, normalize_weights
from lipsync.models.postfilter import check_closure, close_lips, closed_pose, scale_spread, spread_scale

DEFAULT_ALPHA_GRID = tuple(float(v) for v in np.logspace(0, 4, 9))
DEFAULT_OFFSET_GRID = (-0.04, -0.02, 0.0, 0.02, 0.04)
DEFAULT_SMOOTHING_GRID = (0.0, 0.02, 0.03, 0.04, 0.06)


def window_offsets(bounds, step):
    """Offsets (s) every ``step`` from ``bounds[0]`` to ``bounds[1]``, through 0."""
    lo, hi = (float(b) for b in bounds)
    step = float(step)
    if not (step > 0 and lo <= 0 <= hi):
        raise InputError(f"window {bounds!r} must contain 0 and step {step!r} must be positive")
    return np.round(np.arange(np.ceil(lo / step - 1e-9), np.floor(hi / step + 1e-9) + 1) * step, 6)


def frame_features(line, times, phone_offsets, audio_offsets, n_mels, audio_cache=None, model="context"):
    """Phone context and audio features of ``line`` at ``times``.

    Parameters
    ----------
    line : Line
    times : ndarray, (T,)
        Frame times (s).
    phone_offsets : ndarray, (O,)
        Offsets (s) of the phone samples (:func:`lipsync.phone_features.phone_context`).
    audio_offsets : ndarray, (A,) or None
        Offsets (s) of the audio samples; None for no audio columns.
    n_mels : int
    audio_cache : dict, optional
        Log-mel features by ``id(line)``, filled and reused (fitting reads each clip often).
    model : str
        The model named when the line has no audio.

    Returns
    -------
    ndarray, (T, context_size(O) + A × (n_mels + 1))
        Phone columns first, then the audio columns offset by offset.

    Raises
    ------
    InputError
        Audio columns asked of a line without audio (named).
    """
    from lipsync.audio_features import log_mel, sample_at
    from lipsync.phone_features import phone_context

    blocks = [phone_context(line.phones, times, phone_offsets)]
    if audio_offsets is not None:
        if line.audio is None:
            raise InputError(f"the {model} model uses audio, but the line has none", line.id)
        key = id(line)
        if audio_cache is not None and key in audio_cache:
            mel = audio_cache[key]
        else:
            mel = log_mel(line.audio, line.sr, n_mels, source=line.id)
            if audio_cache is not None:
                audio_cache[key] = mel
        blocks += [sample_at(mel, times + o) for o in audio_offsets]
    return np.hstack(blocks)


def _smooth(W, times, sigma):
    """Gaussian smoothing of a trajectory over time (σ in seconds; frames at ``times``)."""
    if sigma <= 0 or len(W) < 2:
        return W
    from scipy.ndimage import gaussian_filter1d

    step = np.median(np.diff(times))
    return gaussian_filter1d(W, sigma / step, axis=0, mode="nearest") if step > 0 else W


class ContextModel(MouthModel):
    """Ridge regression of key-shape weights on phone context and audio (module docstring).

    Parameters
    ----------
    phone_window : (float, float)
        Seconds before (negative) and after the frame whose phones are read.
    phone_step : float
        Seconds between the phone samples of the window.
    audio : bool
        Use the line's audio (lines without audio use the phone-only fit).
    audio_window : (float, float)
    audio_step : float
        The window of audio features, as for the phones.
    n_mels : int
        Mel bands of the audio features.
    alpha : float or "auto"
        Ridge strength on standardised features.
    smoothing : float or "auto"
        σ (s) of the Gaussian smoothing of the output; 0 (none) by default: the
        cross-validated weight error barely prefers a light smoothing, while the unsmoothed
        output already moves less than the actor's mouth (the bench's ``smoothness`` below 1).
    offset : float or "auto"
        Lag of the mouth behind the sound (s), :mod:`lipsync.models.base`.
    variance_scaling : bool
        Scale the output's deviations from the training mean to the real weights' spread.
    closure : float in [0, 1]
        Blend toward the closed pose at the middle of every /p b m/ (0: off).
    alpha_grid, smoothing_grid, offset_grid : sequence of float
        Candidates for ``"auto"``.
    n_folds : int
        Cross-validation folds (by clip).

    Attributes
    ----------
    offsets_phone_, offsets_audio_ : ndarray
        The window sample offsets (s).
    mean_, scale_ : ndarray, (F,)
        Feature standardisation.
    coef_ : ndarray, (F, K)
    intercept_ : ndarray, (K,)
        The fit on all features (phone columns first, then audio).
    phone_coef_, phone_intercept_ : ndarray
        The phone-only fit, for lines without audio.
    alpha_, phone_alpha_, smoothing_, offset_ : float
    spread_mean_ : ndarray, (K,)
        Training mean of the real weights (the centre of the variance scaling).
    spread_scale_, phone_spread_scale_ : ndarray, (K,)
        Variance scaling factors of the full and the phone-only fit (ones without
        ``variance_scaling``).
    closed_pose_ : ndarray, (K,)
        Mean real weights at the middle of the training clips' bilabials (NaN if they have
        none: no closure).
    cv_results_ : dict
        ``offset``, ``smoothing``, ``alpha`` grids and ``rmse`` (offset × smoothing × α) for
        the full and the phone-only fit.
    n_weights_ : int
        K.
    n_clips_ : int
        Training clips fitted on.
    """

    kind = "context"

    def __init__(self, phone_window=(-0.4, 0.4), phone_step=0.04, audio=True, audio_window=(-0.1, 0.1),
                 audio_step=0.02, n_mels=40, alpha="auto", smoothing=0.0, offset="auto",
                 variance_scaling=True, closure=1.0, alpha_grid=DEFAULT_ALPHA_GRID,
                 smoothing_grid=DEFAULT_SMOOTHING_GRID, offset_grid=DEFAULT_OFFSET_GRID, n_folds=5):
        self.phone_window = phone_window
        self.phone_step = phone_step
        self.audio = audio
        self.audio_window = audio_window
        self.audio_step = audio_step
        self.n_mels = n_mels
        self.alpha = alpha
        self.smoothing = smoothing
        self.offset = offset
        self.variance_scaling = variance_scaling
        self.closure = closure
        self.alpha_grid = alpha_grid
        self.smoothing_grid = smoothing_grid
        self.offset_grid = offset_grid
        self.n_folds = n_folds

    # ------------------------------------------------------------------ features
    def _offsets(self):
        return window_offsets(self.phone_window, self.phone_step), window_offsets(self.audio_window, self.audio_step)

    def _n_phone_columns(self):
        from lipsync.phone_features import context_size

        return context_size(len(self._offsets()[0]))

    def _features(self, line, times, audio_cache=None):
        """(T, F) features of ``line`` at ``times`` (audio columns only with ``audio``)."""
        phone_offsets, audio_offsets = self._offsets()
        return frame_features(line, times, phone_offsets, audio_offsets if self.audio else None, self.n_mels,
                              audio_cache, self.kind)

    # ------------------------------------------------------------------ fitting
    def _check_params(self):
        for name in ("alpha", "smoothing", "offset"):
            value = getattr(self, name)
            if not (value == "auto" or (isinstance(value, (int, float)) and np.isfinite(value))):
                raise InputError(f"{name} must be a number or 'auto', got {value!r}")
        if self.alpha != "auto" and not float(self.alpha) > 0:
            raise InputError(f"alpha must be > 0, got {self.alpha}")
        if self.smoothing != "auto" and not float(self.smoothing) >= 0:
            raise InputError(f"smoothing must be >= 0, got {self.smoothing}")
        check_closure(self.closure)
        self._offsets()

    def fit(self, lines, targets):
        """Fit on training clips.

        Parameters
        ----------
        lines : sequence of Line
            With audio when ``audio`` is set.
        targets : sequence of (times (T,), weights (T, K))
            Each clip's frame times (s) and real weights (NaN rows: invalid frames).

        Returns
        -------
        self
        """
        self._check_params()
        data = check_training(lines, targets, self.kind if self.audio else None)
        grid = {name: ([float(getattr(self, name))] if getattr(self, name) != "auto"
                       else [float(v) for v in getattr(self, f"{name}_grid")])
                for name in ("offset", "smoothing", "alpha")}
        audio_cache = {}
        self.cv_results_ = {}
        # Two stages instead of the whole offset × smoothing × α cube (each offset costs new
        # features and Gram matrices): α and smoothing at the starting offset, then the
        # offset and smoothing at that α.
        start = 0.0 if self.offset == "auto" else grid["offset"][0]
        alpha, phone_alpha, smoothing = grid["alpha"][0], grid["alpha"][0], grid["smoothing"][0]
        if len(grid["alpha"]) > 1 or len(grid["smoothing"]) > 1:
            full, phone = self._cv_table(data, [start], grid["smoothing"], grid["alpha"], audio_cache)
            s, a = np.unravel_index(np.nanargmin(full[0]), full[0].shape)
            smoothing, alpha = grid["smoothing"][s], grid["alpha"][a]
            phone_alpha = grid["alpha"][int(np.nanargmin(phone[0, s]))] if phone is not None else alpha
            self.cv_results_["alpha"] = {"offset": start, "smoothing": grid["smoothing"], "alpha": grid["alpha"],
                                         "rmse": full[0].tolist(),
                                         "phone_rmse": None if phone is None else phone[0].tolist()}
        offset = start
        if len(grid["offset"]) > 1:
            full, _ = self._cv_table(data, grid["offset"], grid["smoothing"], [alpha], audio_cache, phone=False)
            o, s = np.unravel_index(np.nanargmin(full[:, :, 0]), full.shape[:2])
            offset, smoothing = grid["offset"][o], grid["smoothing"][s]
            self.cv_results_["offset"] = {"alpha": alpha, "smoothing": grid["smoothing"], "offset": grid["offset"],
                                          "rmse": full[:, :, 0].tolist()}
        self.offset_, self.smoothing_, self.alpha_, self.phone_alpha_ = offset, smoothing, alpha, phone_alpha
        X = [self._features(line, t - self.offset_, audio_cache) for line, t, _, _ in data]
        fold, n_folds = fold_of(len(data), self.n_folds)
        stats = _GramStats(X, [w for _, _, w, _ in data], [v for *_, v in data], fold, n_folds)
        full = stats.fold_solver(None, None)
        self.mean_, self.scale_ = full.mean, full.scale
        self.coef_, self.intercept_ = full.coefficients(self.alpha_)
        if self.audio:
            phone = stats.fold_solver(None, self._n_phone_columns())
            self.phone_coef_, self.phone_intercept_ = phone.coefficients(self.phone_alpha_)
        else:
            self.phone_alpha_ = self.alpha_
            self.phone_coef_, self.phone_intercept_ = self.coef_, self.intercept_
        self.n_weights_ = K = int(self.coef_.shape[1])
        real = [w for _, _, w, _ in data]
        self.spread_mean_ = np.nanmean(np.vstack(real), axis=0)
        self.spread_scale_ = self.phone_spread_scale_ = np.ones(K)
        if self.variance_scaling:
            self.spread_scale_ = spread_scale(real, self._cv_predictions(stats, X, data, fold, None, self.alpha_),
                                              self.spread_mean_)
            self.phone_spread_scale_ = (spread_scale(real, self._cv_predictions(
                stats, X, data, fold, self._n_phone_columns(), self.phone_alpha_), self.spread_mean_)
                if self.audio else self.spread_scale_)
        pose = closed_pose([line for line, *_ in data], [(t - self.offset_, w) for _, t, w, _ in data])
        self.closed_pose_ = np.full(K, np.nan) if pose is None else pose
        self.n_clips_ = len(data)
        return self

    def _cv_predictions(self, stats, X, data, fold, columns, alpha):
        """Each clip's smoothed prediction by the fit on the other folds (the variance scaling's input)."""
        out = [None] * len(data)
        for f in np.unique(fold):
            solver = stats.fold_solver(f, columns)
            coef, intercept = solver.coefficients(alpha)
            for c in np.flatnonzero(fold == f):
                x = X[c] if columns is None else X[c][:, :columns]
                out[c] = _smooth(((x - solver.mean) / solver.scale) @ coef + intercept, data[c][1], self.smoothing_)
        return out

    def _cv_table(self, data, offsets, smoothings, alphas, audio_cache, phone=True):
        """Cross-validated RMSE, (offsets, smoothings, alphas), of the full and the phone-only fit."""
        fold, n_folds = fold_of(len(data), self.n_folds)
        n_phone = self._n_phone_columns()
        parts = [("full", None)] + ([("phone", n_phone)] if phone and self.audio else [])
        shape = (len(offsets), len(smoothings), len(alphas))
        sq = {name: np.zeros(shape) for name, _ in parts}
        count = np.zeros(shape)
        for i, offset in enumerate(offsets):
            X = [self._features(line, t - offset, audio_cache) for line, t, _, _ in data]
            stats = _GramStats(X, [w for _, _, w, _ in data], [v for *_, v in data], fold, n_folds)
            for f in range(n_folds):
                for name, columns in parts:
                    predict = stats.fold_solver(f, columns).predictor(alphas)
                    for c in np.flatnonzero(fold == f):
                        _, times, weights, valid = data[c]
                        preds = predict(X[c] if columns is None else X[c][:, :columns])
                        for a, pred in enumerate(preds):
                            for s, sigma in enumerate(smoothings):
                                out = _finish(pred, times, sigma)
                                sq[name][i, s, a] += np.sum((out[valid] - weights[valid]) ** 2)
                        if name == "full":
                            count[i] += weights[valid].size
        return cv_rmse(sq["full"], count), (cv_rmse(sq["phone"], count) if "phone" in sq else None)

    # ------------------------------------------------------------------ prediction
    def _predict(self, line, times):
        if self.audio and line.audio is not None:
            X = self._features(line, times)
            coef, intercept, spread = self.coef_, self.intercept_, self.spread_scale_
        else:
            model = self if not self.audio else self._phone_only()
            X = model._features(line, times)
            coef, intercept, spread = self.phone_coef_, self.phone_intercept_, self.phone_spread_scale_
        n = coef.shape[0]
        Z = (X - self.mean_[:n]) / self.scale_[:n]
        W = scale_spread(_smooth(Z @ coef + intercept, times, self.smoothing_), self.spread_mean_, spread)
        if np.isfinite(self.closed_pose_).all():
            W = close_lips(W, line.phones, times, self.closed_pose_, self.closure)
        return normalize_weights(W)

    def _phone_only(self):
        clone = ContextModel(**{**self.get_params(), "audio": False})
        return clone

    def learned_state(self):
        """Arrays and values that :func:`lipsync.models.save_model` stores."""
        return {name: getattr(self, name) for name in (
            "offset_", "smoothing_", "alpha_", "phone_alpha_", "mean_", "scale_", "coef_", "intercept_",
            "phone_coef_", "phone_intercept_", "spread_mean_", "spread_scale_", "phone_spread_scale_",
            "closed_pose_", "cv_results_", "n_weights_", "n_clips_")}

    def set_learned_state(self, state):
        for name, value in state.items():
            setattr(self, name, value)
        for name in ("offset_", "smoothing_", "alpha_", "phone_alpha_"):
            setattr(self, name, float(getattr(self, name)))
        self.n_weights_, self.n_clips_ = int(self.n_weights_), int(self.n_clips_)
        self.cv_results_ = dict(self.cv_results_)
        return self


def _finish(pred, times, sigma):
    """Smoothing, then non-negative rows summing to one."""
    from lipsync.models.base import normalize_weights

    return normalize_weights(_smooth(pred, times, sigma))


class _GramStats:
    """Per-fold sufficient statistics of ridge regression (X^T X, X^T Y, sums) over valid frames."""

    def __init__(self, X, W, valid, fold, n_folds):
        F = X[0].shape[1]
        K = W[0].shape[1]
        self.n = np.zeros(n_folds)
        self.sx = np.zeros((n_folds, F))
        self.sy = np.zeros((n_folds, K))
        self.xx = np.zeros((n_folds, F, F))
        self.xy = np.zeros((n_folds, F, K))
        for x, w, v, f in zip(X, W, valid, fold):
            x, w = x[v], w[v]
            self.n[f] += len(x)
            self.sx[f] += x.sum(axis=0)
            self.sy[f] += w.sum(axis=0)
            self.xx[f] += x.T @ x
            self.xy[f] += x.T @ w

    def fold_solver(self, fold, columns):
        """A ridge solver on all folds but ``fold`` (None: all), on the first ``columns`` columns."""
        keep = np.ones(len(self.n), bool)
        if fold is not None:
            keep[fold] = False
        cut = slice(None) if columns is None else slice(0, columns)
        n = self.n[keep].sum()
        mean_x = self.sx[keep].sum(axis=0)[cut] / n
        mean_y = self.sy[keep].sum(axis=0) / n
        xx = self.xx[keep].sum(axis=0)[cut, cut] - n * np.outer(mean_x, mean_x)
        xy = self.xy[keep].sum(axis=0)[cut] - n * np.outer(mean_x, mean_y)
        return _RidgeSolver(xx, xy, mean_x, mean_y, n)


class _RidgeSolver:
    """Ridge on standardised features: one Cholesky factorisation per α.

    (An eigendecomposition would serve every α at once, but LAPACK's symmetric eigensolver
    costs more than ten Cholesky factorisations of the same matrix.)
    """

    def __init__(self, xx, xy, mean_x, mean_y, n):
        var = np.diag(xx) / n
        # constant columns (a phone never seen at some offset) get scale 1: their weight is 0
        self.scale = np.where(var > 1e-12, np.sqrt(np.maximum(var, 1e-12)), 1.0)
        self.mean, self.mean_y = mean_x, mean_y
        self.gram = xx / np.outer(self.scale, self.scale)
        self.rhs = xy / self.scale[:, None]

    def coefficients(self, alpha):
        """(coef (F, K) for standardised features, intercept (K,))."""
        from scipy.linalg import cho_factor, cho_solve

        system = self.gram.copy()
        system[np.diag_indices_from(system)] += float(alpha)
        return cho_solve(cho_factor(system, lower=True, check_finite=False), self.rhs, check_finite=False), self.mean_y

    def predictor(self, alphas):
        """A function X (T, F) -> list over ``alphas`` of (T, K) predictions."""
        coefs = np.hstack([self.coefficients(a)[0] for a in alphas])
        k = len(self.mean_y)

        def predict(X):
            out = ((X - self.mean) / self.scale) @ coefs + np.tile(self.mean_y, len(alphas))
            return [out[:, i * k:(i + 1) * k] for i in range(len(alphas))]

        return predict
