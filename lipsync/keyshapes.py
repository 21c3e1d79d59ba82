"""Key-shape identification: the exemplar frames of the training set (:class:`KeyShapes`).

Affinity Propagation (:mod:`lipsync.affinity`, exact or staged at scale) picks exemplar
frames among the valid training frames with the similarity ``s(i, k) = -||f_i - f_k||^2`` of
their features (:mod:`lipsync.features`) and one preference for every frame (by default a
multiple of the median similarity); K is whatever AP finds. The exemplars are the key-shapes:
real frames, with their landmarks and mouth images, that the artist sculpts.

AP's non-convergence raises :class:`lipsync.errors.ConvergenceError` naming ``damping`` and
``max_iter``.

Key-shapes file (NPZ, :func:`save_keyshapes` / :func:`load_keyshapes`), K key-shapes:

=====================  ==================  ================================================
``features``           (K, D) float        feature vectors S_i (the rows of Eq. 1)
``clip``               (K,) str            training clip of each exemplar
``frame``              (K,) int            frame index in that clip
``time``               (K,) float          time of that frame, s
``canonical``          (K, 478, 3) float   head-pose-free landmarks, canonical cm
``mouth_crop``         (K, 48, 96) uint8   aligned grayscale mouth image
``crop_center``        (K, 3) float        canonical cm of the crop centre (NaN if unknown)
``crop_pixel_size``    (K,) float          canonical cm per crop pixel (NaN if unknown)
``cluster_size``       (K,) int            training frames nearest to each key-shape
``mouth_opening``      (K,) float          inner-lip opening, canonical cm
``neutral_index``      ()  int             key-shape with the smallest mouth opening
``feature_mean``       (D,) float          mean training feature (for relative errors)
``feature_spread``     () float            RMS distance of training features to their mean
``preference``         () float            AP preference used (absolute)
``params``             () str              JSON of the identification settings and stats
``transform_*``                            the fitted :class:`lipsync.features.FrameFeaturizer`
=====================  ==================  ================================================

Inputs are frame NPZ paths (:mod:`lipsync.tracking`; only the fields
``KeyShapes.FRAME_FIELDS`` are read) or frame records, mappings with at least ``valid`` (T,)
bool and ``canonical`` (T, 478, 3), and ``time`` (T,), ``mouth_crop`` (T, 48, 96) uint8,
``crop_center`` (3,), ``crop_pixel_size`` () where present (the crops are needed for
appearance features). Only valid frames are used; their features must be finite.
"""

import inspect
import json
import os
import time as _time
from pathlib import Path

import numpy as np

from lipsync.affinity import median_similarity, select_exemplars
from lipsync.errors import InputError
from lipsync.features import FrameFeaturizer, mouth_opening, valid_mask
from lipsync.nnls import nnls_weights
from lipsync.tracking import load_frames


# --------------------------------------------------------------------------- frame records
def _as_clips(frames):
    """Normalise the accepted inputs to a list of (clip id, record, source)."""
    if isinstance(frames, (str, Path)):
        frames = [frames]
    if isinstance(frames, dict):
        items = list(frames.items())
    else:
        items = [(Path(p).stem, p) for p in frames]
    clips = []
    for clip, rec in items:
        source = rec if isinstance(rec, (str, Path)) else clip
        record = load_frames(rec, KeyShapes.FRAME_FIELDS) if isinstance(rec, (str, Path)) else rec
        for name in ("valid", "canonical"):
            if name not in record:
                raise InputError(f"frame record lacks field {name!r}", source)
        clips.append((str(clip), record, source))
    if not clips:
        raise InputError("no training clips given", "frames")
    return clips


# --------------------------------------------------------------------------- estimator
class KeyShapes:
    """Identify key-shapes (exemplar frames) of a training set by Affinity Propagation.

    Parameters
    ----------
    features : {"landmarks", "appearance", "both"}
        Frame features (:mod:`lipsync.features`).
    n_components : int
        PCA components of the mouth crops (appearance features).
    appearance_weight : float
        Weight of the appearance block in ``"both"``.
    preference : "median" or float
        ``"median"``: ``preference_factor`` times the median pairwise similarity; a number
        is used as the absolute preference (negative squared feature distance).
    preference_factor : float
        Multiplies the median; larger gives fewer key-shapes. The default 30 gives K = 22
        on the 14,700 valid frames of the 196 tracked GRID s1 clips (factor 10 gave 46; the
        plain median already gives 59 on 1,500 of them): each key-shape needs a sculpt and is
        one dimension of the phoneme model, and halving K from 46 to 23 raised the mean
        relative NNLS error only from 0.26 to 0.30. At a fixed factor K grows with the
        number of frames (42 on the 36,000-frame benchmark set).
    damping, max_iter, convergence_iter
        AP settings (sklearn's default damping 0.5 does not converge on frames).
    max_exact, chunk_size, dedup_threshold, oversegment
        Scale settings, see :func:`lipsync.affinity.select_exemplars`.
    n_jobs : int, optional
        Threads for the chunks; default the number of CPUs (results do not depend on it).
    random_state : int

    Attributes
    ----------
    featurizer_ : FrameFeaturizer
    keyshapes_ : (K, D) float
    clip_, frame_, time_ : (K,) str, int, float
    canonical_ : (K, 478, 3) float
    mouth_crop_ : (K, 48, 96) uint8
    crop_center_ : (K, 3) float
    crop_pixel_size_ : (K,) float
    cluster_size_ : (K,) int
    mouth_opening_ : (K,) float
    neutral_index_ : int
    n_keyshapes_ : int
    feature_mean_ : (D,) float
    feature_spread_ : float
    preference_ : float
    stats_ : dict
        AP stages and iterations, ``seconds`` (whole fit, wall) and ``peak_rss_gib``
        (peak resident memory of the process so far).
    train_features_ : (N, D) float
        Features of the valid training frames (not saved).
    train_labels_ : (N,) int
    """

    #: The fields of a frame NPZ (:mod:`lipsync.tracking`) that fitting and transforming read.
    FRAME_FIELDS = ("time", "valid", "canonical", "mouth_crop", "crop_center", "crop_pixel_size")

    def __init__(self, features="landmarks", n_components=30, appearance_weight=1.0,
                 preference="median", preference_factor=30.0, damping=0.9, max_iter=1000,
                 convergence_iter=15, max_exact=2000, chunk_size=1000, dedup_threshold=0.0,
                 oversegment=0.25, n_jobs=None, random_state=0):
        self.features = features
        self.n_components = n_components
        self.appearance_weight = appearance_weight
        self.preference = preference
        self.preference_factor = preference_factor
        self.damping = damping
        self.max_iter = max_iter
        self.convergence_iter = convergence_iter
        self.max_exact = max_exact
        self.chunk_size = chunk_size
        self.dedup_threshold = dedup_threshold
        self.oversegment = oversegment
        self.n_jobs = n_jobs
        self.random_state = random_state

    def _check_params(self):
        if not (0.5 <= self.damping < 1):
            raise InputError(f"damping must be in [0.5, 1), got {self.damping}", "config")
        if isinstance(self.preference, str):
            if self.preference != "median":
                raise InputError(f"preference must be 'median' or a number, got "
                                 f"{self.preference!r}", "config")
        elif not np.isfinite(self.preference):
            raise InputError("preference must be finite", "config")
        if not (np.isfinite(self.preference_factor) and self.preference_factor > 0):
            raise InputError("preference_factor must be a positive number", "config")
        if self.max_exact < 2 or self.chunk_size < 2 or self.max_iter < 1:
            raise InputError("max_exact, chunk_size and max_iter must be >= 2", "config")

    def fit(self, frames):
        """Featurise the valid frames of all clips and pick the exemplars.

        Parameters
        ----------
        frames : dict clip -> record or path, or list of frame NPZ paths

        Returns
        -------
        self

        Raises
        ------
        InputError
            Fewer than 2 valid frames, all frames identical, or non-finite features.
        ConvergenceError
            AP did not converge (raise ``damping`` or ``max_iter``).
        """
        self._check_params()
        t0 = _time.perf_counter()
        clips = _as_clips(frames)
        need_crops = self.features != "landmarks"
        canon, crops, times, clip_no, frame_no, names, geom = [], [], [], [], [], [], []
        for c, (clip, rec, source) in enumerate(clips):
            ok = valid_mask(rec)
            idx = np.flatnonzero(ok)
            canon.append(np.asarray(rec["canonical"], dtype=np.float32)[idx])
            if "mouth_crop" in rec:
                crops.append(np.asarray(rec["mouth_crop"], dtype=np.uint8)[idx])
            elif need_crops:
                raise InputError("frame record lacks field 'mouth_crop'", source)
            t = np.asarray(rec["time"], dtype=float) if "time" in rec else np.full(len(ok), np.nan)
            times.append(t[idx])
            clip_no.append(np.full(len(idx), c))
            frame_no.append(idx)
            names.append(clip)
            geom.append(np.r_[np.asarray(rec.get("crop_center", np.full(3, np.nan)), float),
                              float(rec.get("crop_pixel_size", np.nan))])
        canon = np.concatenate(canon)
        crops = np.concatenate(crops) if len(crops) == len(clips) else None
        times, clip_no, frame_no = map(np.concatenate, (times, clip_no, frame_no))
        n = len(canon)
        if n < 2:
            raise InputError(f"need at least 2 valid frames for key-shapes, got {n}",
                             clips[0][2] if len(clips) == 1 else "frames")
        self.featurizer_ = FrameFeaturizer(self.features, self.n_components,
                                           self.appearance_weight, self.random_state)
        self.featurizer_.fit(canon, crops)
        X = self.featurizer_.transform_valid(canon, crops)
        if not np.isfinite(X).all():
            bad = np.flatnonzero(~np.isfinite(X).all(1))[0]
            raise InputError(f"valid frame {frame_no[bad]} has non-finite features (NaN or "
                             "infinite landmarks)", names[clip_no[bad]])
        self.feature_mean_ = X.mean(0)
        self.feature_spread_ = float(np.sqrt(((X - self.feature_mean_) ** 2).sum(1).mean()))
        if self.feature_spread_ <= 1e-12 * max(1.0, float(np.abs(X).max())):
            raise InputError(f"all {n} valid frames have identical features; key-shapes need "
                             "varied mouth shapes", "frames")
        pref = median_similarity(X, self.random_state)
        if isinstance(self.preference, str):
            pref *= self.preference_factor
        else:
            pref = float(self.preference)
        ex, labels, stats = select_exemplars(
            X, clip_no, pref, self.damping, self.max_iter, self.convergence_iter,
            self.max_exact, self.chunk_size, self.dedup_threshold, self.oversegment,
            self.n_jobs or os.cpu_count() or 1, self.random_state)
        self.preference_ = pref
        self.keyshapes_ = X[ex]
        self.clip_ = np.asarray([names[c] for c in clip_no[ex]])
        self.frame_ = frame_no[ex]
        self.time_ = times[ex]
        self.canonical_ = canon[ex].astype(float)
        self.mouth_crop_ = (crops[ex] if crops is not None
                            else np.zeros((len(ex), 48, 96), dtype=np.uint8))
        geom = np.asarray(geom)[clip_no[ex]]
        self.crop_center_, self.crop_pixel_size_ = geom[:, :3], geom[:, 3]
        self.cluster_size_ = np.bincount(labels, minlength=len(ex))
        self.mouth_opening_ = mouth_opening(self.canonical_)
        self.neutral_index_ = int(np.argmin(self.mouth_opening_))
        self.n_keyshapes_ = len(ex)
        self.train_features_ = X
        self.train_labels_ = labels
        stats["seconds"] = _time.perf_counter() - t0
        stats["peak_rss_gib"] = _peak_rss_gib()
        self.stats_ = stats
        return self

    def transform(self, frames, clip="frames"):
        """Features of one clip's frames in this training set's feature space.

        Returns
        -------
        features : (T, D) float
            NaN rows for invalid frames.
        ok : (T,) bool
        """
        return self.featurizer_.transform(frames, clip)

    @classmethod
    def _param_names(cls):
        return [p for p in inspect.signature(cls.__init__).parameters if p != "self"]

    def get_params(self, deep=True):
        """The hyperparameters (the constructor's arguments) as a dict.

        Parameters
        ----------
        deep : bool
            Accepted for scikit-learn compatibility; no parameter is an estimator.
        """
        return {k: getattr(self, k) for k in self._param_names()}

    def set_params(self, **params):
        """Set hyperparameters by name (as the constructor takes them); returns ``self``.

        Raises
        ------
        InputError
            A name that is not a constructor argument.
        """
        unknown = sorted(set(params) - set(self._param_names()))
        if unknown:
            raise InputError(f"unknown KeyShapes parameters {unknown}; valid: {self._param_names()}",
                             "config")
        for k, v in params.items():
            setattr(self, k, v)
        return self


def identify_keyshapes(frames, **config):
    """Fit :class:`KeyShapes` with ``config`` (its parameters) on ``frames``; return it."""
    return KeyShapes(**config).fit(frames)


#: The key-shapes file's arrays (module docstring) and the fitted attributes they hold, in file
#: order, with the type an attribute has ("array", "str" array, "int" array or scalar, "float"
#: scalar). The featurizer (``transform_*``), ``stats_`` (in ``params``) and ``n_keyshapes_``
#: (the number of rows) are stored beside them; the training features are not.
FILE_FIELDS = (
    ("features", "keyshapes_", "array"),
    ("clip", "clip_", "str"),
    ("frame", "frame_", "int"),
    ("time", "time_", "array"),
    ("canonical", "canonical_", "array"),
    ("mouth_crop", "mouth_crop_", "array"),
    ("crop_center", "crop_center_", "array"),
    ("crop_pixel_size", "crop_pixel_size_", "array"),
    ("cluster_size", "cluster_size_", "array"),
    ("mouth_opening", "mouth_opening_", "array"),
    ("neutral_index", "neutral_index_", "int"),
    ("feature_mean", "feature_mean_", "array"),
    ("feature_spread", "feature_spread_", "float"),
    ("preference", "preference_", "float"),
)


def _to_file(value, kind):
    value = np.asarray(value)
    return value.astype(str) if kind == "str" else value


def _from_file(a, kind):
    if kind == "int":
        return int(a) if a.ndim == 0 else a.astype(int)
    if kind == "float":
        return float(a)
    return a


#: What depends on the machine and the run, not on the frames and settings: left out of the
#: key-shapes file and the metrics (a cached file holds the same bytes on every run).
RUN_PARAMS = ("n_jobs",)
RUN_STATS = ("seconds", "peak_rss_gib")


def _result_stats(stats):
    return {k: v for k, v in stats.items() if k not in RUN_STATS}


def save_keyshapes(path, keyshapes):
    """Write a fitted :class:`KeyShapes` as the key-shapes NPZ (module docstring), atomically.

    The file holds the settings and AP statistics without :data:`RUN_PARAMS` and
    :data:`RUN_STATS`, so that equal frames and settings give equal bytes.
    """
    from lipsync.atomic import save_npz

    ks = keyshapes
    params = {k: v for k, v in ks.get_params().items() if k not in RUN_PARAMS}
    meta = {"params": params, "stats": _result_stats(ks.stats_)}
    arrays = {key: _to_file(getattr(ks, attr), kind) for key, attr, kind in FILE_FIELDS}
    save_npz(path, **arrays, params=np.asarray(json.dumps(meta, default=_jsonable)),
             **ks.featurizer_.to_arrays())


def load_keyshapes(path):
    """Read a key-shapes NPZ into a fitted :class:`KeyShapes` (without training features).

    Raises
    ------
    InputError
        Unreadable file or missing fields.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            a = {k: npz[k] for k in npz.files}
        meta = json.loads(str(a["params"]))
        ks = KeyShapes(**meta["params"])
        ks.featurizer_ = FrameFeaturizer.from_arrays(a)
        for key, attr, kind in FILE_FIELDS:
            setattr(ks, attr, _from_file(a[key], kind))
        ks.stats_ = meta["stats"]
        ks.n_keyshapes_ = len(ks.keyshapes_)
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"not a readable key-shapes file: {exc}", path) from exc
    return ks


def keyshape_metrics(keyshapes, features=None, random_state=0):
    """Reconstruction quality of the key-shapes against k-means and PCA with the same K.

    Parameters
    ----------
    keyshapes : lipsync.keyshapes.KeyShapes
    features : (N, D) float, optional
        Frames to evaluate (default: the training features ``keyshapes.train_features_``).
    random_state : int
        Seed of k-means.

    Returns
    -------
    dict
        ``K``, ``n_frames``, and for ``ap`` (key-shapes, NNLS), ``kmeans`` (K centroids,
        NNLS) and ``pca`` (K components, unconstrained, around the mean): ``mean`` and
        ``p95`` of the per-frame relative error; ``share_max_weight_ge_0_5`` and
        ``mean_weight_sum`` for the NNLS fits.
    """
    from sklearn.cluster import KMeans
    from sklearn.decomposition import PCA

    X = keyshapes.train_features_ if features is None else np.asarray(features, float)
    X = X[np.isfinite(X).all(axis=1)]
    K = keyshapes.n_keyshapes_
    spread = keyshapes.feature_spread_

    def summary(err, W=None):
        rel = err / spread
        out = {"mean": float(rel.mean()), "p95": float(np.percentile(rel, 95))}
        if W is not None:
            out["share_max_weight_ge_0_5"] = float((W.max(axis=1) >= 0.5).mean())
            out["mean_weight_sum"] = float(W.sum(axis=1).mean())
        return out

    W, res = nnls_weights(X, keyshapes.keyshapes_)
    result = {"K": int(K), "n_frames": int(len(X)),
              "error": "||f - f_hat|| / training feature spread", "ap": summary(res, W)}
    km = KMeans(n_clusters=K, n_init=3, random_state=random_state).fit(keyshapes.train_features_)
    Wk, resk = nnls_weights(X, km.cluster_centers_)
    result["kmeans"] = summary(resk, Wk)
    n_pca = min(K, X.shape[1], len(keyshapes.train_features_))
    pca = PCA(n_components=n_pca, random_state=random_state).fit(keyshapes.train_features_)
    rec = pca.inverse_transform(pca.transform(X))
    result["pca"] = summary(np.linalg.norm(X - rec, axis=1))
    result["pca"]["n_components"] = int(n_pca)
    return result


def _peak_rss_gib():
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def _jsonable(x):
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x))


def build_keyshapes(frames, keyshapes_path, sheet_path=None, metrics_path=None, **config):
    """Whole ``keyshapes`` rule: identify, write the key-shapes file, contact sheet, metrics.

    Parameters
    ----------
    frames : dict clip -> record or path, or list of frame NPZ paths
    keyshapes_path : str or os.PathLike
        Key-shapes NPZ (module docstring).
    sheet_path, metrics_path : str or os.PathLike, optional
        Contact sheet PNG (:func:`lipsync.contact_sheet.contact_sheet`) and metrics JSON
        (:func:`keyshape_metrics` plus the AP statistics: stages,
        iterations; the run's ``seconds`` and ``peak_rss_gib`` stay in ``stats_``).
    **config
        :class:`KeyShapes` parameters.

    Returns
    -------
    KeyShapes
    """
    ks = identify_keyshapes(frames, **config)
    # Everything is computed before anything is written, so a failure leaves no output.
    sheet = metrics = None
    if sheet_path is not None:
        from lipsync.contact_sheet import contact_sheet

        sheet = contact_sheet(ks)
    if metrics_path is not None:
        metrics = keyshape_metrics(ks, random_state=ks.random_state)
        metrics.update(features=ks.features, preference=ks.preference_,
                       neutral_index=ks.neutral_index_, ap=dict(metrics["ap"], **_result_stats(ks.stats_)))
    save_keyshapes(keyshapes_path, ks)
    if sheet is not None:
        from lipsync.contact_sheet import write_png

        write_png(sheet_path, sheet)
    if metrics is not None:
        from lipsync.atomic import write_text

        write_text(metrics_path, json.dumps(metrics, indent=2, default=_jsonable) + "\n")
    return ks
