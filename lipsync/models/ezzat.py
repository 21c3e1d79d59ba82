"""The seed's mouth model: a Gaussian per phoneme and Eq. 2's smooth trajectory (``ezzat``).

Fitting (:meth:`EzzatModel.fit`): every valid training frame is labelled with the phone
sounding at its time (:func:`lipsync.phone_features.phone_labels_at`, at t − offset) and a
:class:`lipsync.phonemes.PhonemeModel` (mean, diagonal variance per phone, viseme
fallbacks) is fitted to the frames' weights. Prediction solves Eq. 2
(:func:`lipsync.synthesis.synthesize_trajectory`: the exact minimiser, sum-to-one per frame).

λ and the offset are chosen together by cross-validation over the training clips
(:mod:`lipsync.models.base`, Folds) when given as ``"auto"``: for each offset of
``offset_grid`` the folds' phoneme models are refitted and every λ of ``lam_grid`` scored; the
pair with the lowest error wins (the smallest λ, then the offset nearest 0, on ties).
``cv_results_`` keeps the whole table. With ``offset=0`` and a given λ this is exactly the
seed's model.

The trajectory is solved on the regular grid t / fps of the training clip (or the output)
and read at the requested times by linear interpolation.
"""

import warnings

import numpy as np

from lipsync.errors import InputError
from lipsync.models.base import MouthModel, check_training, cv_rmse, fold_of

DEFAULT_LAM_GRID = tuple(float(v) for v in np.logspace(-4, 2, 13))
DEFAULT_OFFSET_GRID = tuple(round(float(v), 3) for v in np.arange(-0.12, 0.121, 0.02))


def _solve_rate(times):
    """The regular frame rate of a clip's timestamps (25 for GRID), from their median step."""
    step = np.median(np.diff(times)) if len(times) > 1 else 0.04
    return 1.0 / step if step > 0 else 25.0


class EzzatModel(MouthModel):
    """Gaussian-phoneme model + trajectory synthesis (Eq. 2), the seed's method.

    Parameters
    ----------
    lam : float or "auto"
        Smoothness weight λ (frame-rate independent, :mod:`lipsync.synthesis`), or chosen by
        cross-validation from ``lam_grid``.
    offset : float or "auto"
        Lag of the mouth behind the sound in seconds, or chosen from ``offset_grid``.
    order : {1, 2}
        Order of the difference operator W.
    duration_weight, ref_duration : float
        α and d_ref of the inverse-duration weighting D_i = (d_ref / d_i)^α.
    min_frames : int
        Fewest frames for a phone's own statistics (else viseme fallbacks).
    variance_floor : float
        Variance floor relative to each dimension's overall variance.
    lam_grid, offset_grid : sequence of float
        Candidates for ``"auto"``.
    n_folds : int
        Cross-validation folds (by clip).

    Attributes
    ----------
    phoneme_model_ : lipsync.phonemes.PhonemeModel
        Fitted on all training frames (at the chosen offset).
    lam_ : float
    offset_ : float
    cv_results_ : dict
        ``{"offset": [...], "lam": [...], "rmse": [[...]]}`` (offsets × λ), empty when
        nothing was cross-validated.
    n_weights_ : int
        K.
    n_clips_ : int
        Training clips fitted on.
    """

    kind = "ezzat"

    def __init__(self, lam="auto", offset="auto", order=1, duration_weight=0.5, ref_duration=0.1,
                 min_frames=10, variance_floor=1e-3, lam_grid=DEFAULT_LAM_GRID,
                 offset_grid=DEFAULT_OFFSET_GRID, n_folds=5):
        self.lam = lam
        self.offset = offset
        self.order = order
        self.duration_weight = duration_weight
        self.ref_duration = ref_duration
        self.min_frames = min_frames
        self.variance_floor = variance_floor
        self.lam_grid = lam_grid
        self.offset_grid = offset_grid
        self.n_folds = n_folds

    # ------------------------------------------------------------------ fitting
    def _phoneme_model(self, data, offset):
        from lipsync.phone_features import phone_labels_at
        from lipsync.phonemes import PhonemeModel

        W = np.vstack([w[v] for _, _, w, v in data])
        labels = np.concatenate([phone_labels_at(line.phones, t[v] - offset) for line, t, _, v in data])
        return PhonemeModel(min_frames=self.min_frames, variance_floor=self.variance_floor).fit(W, labels)

    def _trajectories(self, phoneme_model, line, times, lams):
        """Eq. 2's trajectory for each λ of ``lams``, read at ``times``: list of (T, K)."""
        from lipsync.trajectories import resample_trajectory
        from lipsync.synthesis import data_term, normalize_rows, solve_trajectory

        fps = _solve_rate(times)
        n = int(np.floor(max(float(np.max(times, initial=0.0)), 0.0) * fps + 1e-6)) + 1
        precision, rhs = data_term(line.phones, phoneme_model, fps, n, self.duration_weight, self.ref_duration,
                                   source=line.id)
        return [resample_trajectory(normalize_rows(solve_trajectory(precision, rhs, lam * fps ** (2 * self.order - 1),
                                                                    self.order)), fps, times)
                for lam in lams]

    def _check_params(self):
        for name in ("lam", "offset"):
            value = getattr(self, name)
            if not (value == "auto" or (isinstance(value, (int, float)) and np.isfinite(value))):
                raise InputError(f"{name} must be a number or 'auto', got {value!r}")
        if self.lam != "auto" and not float(self.lam) >= 0:
            raise InputError(f"lam must be >= 0, got {self.lam}")
        if self.order not in (1, 2):
            raise InputError(f"order must be 1 or 2, got {self.order!r}")

    def fit(self, lines, targets):
        """Fit on training clips.

        Parameters
        ----------
        lines : sequence of Line
        targets : sequence of (times (T,), weights (T, K))
            Each clip's frame times (s) and real weights (NaN rows: invalid frames).

        Returns
        -------
        self
        """
        self._check_params()
        data = check_training(lines, targets)
        lams = [float(self.lam)] if self.lam != "auto" else [float(v) for v in self.lam_grid]
        offsets = [float(self.offset)] if self.offset != "auto" else [float(v) for v in self.offset_grid]
        self.cv_results_ = {}
        if len(lams) > 1 or len(offsets) > 1:
            rmse = self._cross_validate(data, lams, offsets)
            best = np.unravel_index(np.argmin(np.where(np.isfinite(rmse), rmse, np.inf)
                                              + 1e-12 * np.abs(np.asarray(offsets))[:, None]), rmse.shape)
            self.offset_, self.lam_ = offsets[best[0]], lams[best[1]]
            self.cv_results_ = {"offset": offsets, "lam": lams, "rmse": rmse.tolist()}
        else:
            self.offset_, self.lam_ = offsets[0], lams[0]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.phoneme_model_ = self._phoneme_model(data, self.offset_)
        self.n_weights_ = int(self.phoneme_model_.means_.shape[1])
        self.n_clips_ = len(data)
        return self

    def _cross_validate(self, data, lams, offsets):
        fold, n_folds = fold_of(len(data), self.n_folds)
        sq = np.zeros((len(offsets), len(lams)))
        count = np.zeros((len(offsets), len(lams)))
        for i, offset in enumerate(offsets):
            for f in range(n_folds):
                train = [d for d, k in zip(data, fold) if k != f]
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    model = self._phoneme_model(train, offset)
                for (line, times, weights, valid), k in zip(data, fold):
                    if k != f or not valid.any():
                        continue
                    preds = self._trajectories(model, line, times[valid] - offset, lams)
                    sq[i] += [np.sum((pred - weights[valid]) ** 2) for pred in preds]
                    count[i] += weights[valid].size
        return cv_rmse(sq, count)

    # ------------------------------------------------------------------ prediction
    def _predict(self, line, times):
        return self._trajectories(self.phoneme_model_, line, times, [self.lam_])[0]

    def learned_state(self):
        """Arrays and values that :func:`lipsync.models.save_model` stores (see there)."""
        pm = self.phoneme_model_
        return {"lam_": self.lam_, "offset_": self.offset_, "cv_results_": self.cv_results_,
                "n_weights_": self.n_weights_, "n_clips_": self.n_clips_,
                "phoneme_means": pm.means_, "phoneme_variances": pm.variances_, "phoneme_counts": pm.counts_,
                "phoneme_fallback": pm.fallback_}

    def set_learned_state(self, state):
        from lipsync.arpabet import PHONES
        from lipsync.phonemes import PhonemeModel

        pm = PhonemeModel(min_frames=self.min_frames, variance_floor=self.variance_floor)
        pm.phones_, pm.means_, pm.variances_ = PHONES, state["phoneme_means"], state["phoneme_variances"]
        pm.counts_, pm.fallback_ = state["phoneme_counts"], dict(state["phoneme_fallback"])
        self.phoneme_model_ = pm
        self.lam_, self.offset_ = float(state["lam_"]), float(state["offset_"])
        self.cv_results_, self.n_weights_ = dict(state["cv_results_"]), int(state["n_weights_"])
        self.n_clips_ = int(state["n_clips_"])
        return self
