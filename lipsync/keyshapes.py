"""Key-shape identification: Affinity Propagation over the training frames, at scale.

Affinity Propagation (Frey & Dueck 2007) picks exemplar frames with the similarity
``s(i, k) = -||f_i - f_k||^2`` and one preference for every frame; K is whatever AP finds.
The message passing is scikit-learn's (same updates, damping, convergence test, tie noise
and final refinement; the exemplars agree with :func:`sklearn.cluster.affinity_propagation`
in the tests) fused into a numba kernel with float32 messages and no full-matrix
temporaries (on 2,000 GRID frames: the same 23 exemplars as sklearn in 1.1 s vs 3.3 s CPU);
numba caches the compiled kernel on disk (the first call in a fresh environment compiles for
a few seconds). Dense AP needs O(N^2) time and memory, so for more than ``max_exact`` frames
identification runs in two (or more) stages:

1. *Merge near-duplicate consecutive frames* (optional, ``dedup_threshold > 0``): within a
   clip, runs of frames closer than ``dedup_threshold * spread`` to the run's first frame
   become one unit of weight ``n`` (``spread``: root mean squared distance to the mean).
2. *Chunks:* the units are split by a seeded random permutation into chunks of about
   ``chunk_size``; AP runs on each chunk with the preference scaled by the chunk's share of
   the frames, and its exemplars become candidates that stand for their whole cluster.
3. *Weighted AP on the candidates:* each candidate ``k`` stands for ``w_k`` frames with mean
   ``m_k``; its similarity row is ``s(k, e) = -w_k ||m_k - f_e||^2`` and its diagonal
   ``p - w_k ||m_k - f_k||^2``. Up to a constant per row this is exactly the AP objective
   (sum over the original frames of the similarity to their exemplar, plus ``p`` per
   exemplar) restricted to candidate exemplars, so stage 3 approximates exact AP instead of
   over-counting the candidates. Repeated while the candidates exceed ``max_exact``.

Defaults (``python -m lipsync.bench keyshapes``): ``chunk_size=1000`` and
``oversegment=0.25``; against exact AP on 4,000 GRID frames the staged path's NNLS error was
within 4 % (preference factor 30: 0.386 vs 0.372, K 8 vs 9; factor 5: 0.260 vs 0.264,
K 35 vs 32) at a quarter of the CPU time. Few exemplars are the *same* frames (2 of 9,
8 of 32): on a continuum of mouth shapes many frames are equally good exemplars.
Merging near-duplicates is off by default: at 0.1 x spread it removed only 8 % of the GRID
frames.

Non-convergence at any stage raises :class:`lipsync.errors.ConvergenceError` naming
``damping`` and ``max_iter``.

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

import json
import os
import threading
import time as _time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from lipsync.errors import ConvergenceError, InputError
from lipsync.features import FrameFeaturizer, mouth_opening, valid_mask
from lipsync.nnls import nnls_weights
from lipsync.tracking import load_frames

PAIR_SAMPLE = 50_000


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


# --------------------------------------------------------------------------- AP core
def _sqdist(A, B):
    d = (A * A).sum(1)[:, None] + (B * B).sum(1)[None, :] - 2.0 * (A @ B.T)
    np.maximum(d, 0.0, out=d)
    return d


def _ap_messages(S, damping, max_iter, convergence_iter):
    """Run AP message passing on ``S`` (preferences on its diagonal); numba-compiled."""
    global _AP_KERNEL
    with _AP_LOCK:
        if _AP_KERNEL is None:
            import numba

            _AP_KERNEL = numba.njit(cache=True, nogil=True)(_ap_kernel)
    return _AP_KERNEL(S, damping, max_iter, convergence_iter)


_AP_KERNEL = None
_AP_LOCK = threading.Lock()


def _ap_kernel(S, damping, max_iter, convergence_iter):
    # The updates of sklearn.cluster.affinity_propagation (Frey & Dueck 2007), fused into two
    # row-major passes per iteration (responsibilities with the column sums they feed, then
    # availabilities) instead of about a dozen full-matrix temporaries; messages are stored
    # in S's precision (float32 halves the memory traffic), sums are float64.
    n = S.shape[0]
    R = np.zeros_like(S)
    A = np.zeros_like(S)
    colsum = np.zeros(n)
    history = np.zeros((n, convergence_iter), dtype=np.bool_)
    keep = 1.0 - damping
    for it in range(max_iter):
        colsum[:] = 0.0
        for i in range(n):
            best = -np.inf
            second = -np.inf
            arg = 0
            for k in range(n):
                v = A[i, k] + S[i, k]
                if v > best:
                    second = best
                    best = v
                    arg = k
                elif v > second:
                    second = v
            for k in range(n):
                m = second if k == arg else best
                r = damping * R[i, k] + keep * (S[i, k] - m)
                R[i, k] = r
                if i == k or r > 0.0:
                    colsum[k] += r
        for i in range(n):
            for k in range(n):
                r = R[i, k]
                if i == k:
                    a = colsum[k] - r
                else:
                    a = colsum[k] - (r if r > 0.0 else 0.0)
                    if a > 0.0:
                        a = 0.0
                A[i, k] = damping * A[i, k] + keep * a
        n_ex = 0
        for k in range(n):
            e = A[k, k] + R[k, k] > 0.0
            history[k, it % convergence_iter] = e
            n_ex += e
        if it >= convergence_iter and n_ex > 0:
            stable = True
            for k in range(n):
                s = 0
                for j in range(convergence_iter):
                    s += history[k, j]
                if s != 0 and s != convergence_iter:
                    stable = False
                    break
            if stable:
                return history[:, it % convergence_iter].copy(), it + 1, True
    return history[:, (max_iter - 1) % convergence_iter].copy(), max_iter, False


def weighted_affinity_propagation(X, preference, weights=None, means=None, damping=0.9,
                                  max_iter=1000, convergence_iter=15, random_state=0,
                                  where="frames"):
    """Affinity Propagation where point ``k`` stands for ``weights[k]`` frames around ``means[k]``.

    With unit weights and ``means = X`` this is plain AP with similarity ``-||x_i - x_k||^2``
    and gives the exemplars of :func:`sklearn.cluster.affinity_propagation` (same updates,
    convergence test and final refinement; compiled with numba, messages in float32).

    Parameters
    ----------
    X : (n, D) float
        Candidate exemplars (real frames).
    preference : float
        Preference per exemplar (same units as the similarities, negative).
    weights : (n,) float, optional
        Frames each point stands for; default ones.
    means : (n, D) float, optional
        Mean of those frames; default ``X``.
    damping, max_iter, convergence_iter, random_state
        As in :class:`sklearn.cluster.AffinityPropagation`.
    where : str
        Named in the convergence error message.

    Returns
    -------
    exemplars : (K,) int
        Indices into ``X``, sorted.
    labels : (n,) int
        Exemplar number (0..K-1) of each point.
    n_iter : int

    Raises
    ------
    ConvergenceError
        AP did not converge within ``max_iter`` iterations.
    """
    X = np.asarray(X, dtype=float)
    n = len(X)
    if n == 1:
        return np.array([0]), np.array([0]), 0
    means = X if means is None else np.asarray(means, dtype=float)
    weights = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
    S = -_sqdist(means, X)
    S *= weights[:, None]
    S.flat[:: n + 1] += preference
    # Tiny seeded noise breaks ties between equally good exemplars, as sklearn does.
    rng = np.random.default_rng(random_state)
    eps = np.finfo(np.float32).eps
    S += (eps * S + np.finfo(np.float32).tiny * 100) * rng.standard_normal((n, n))
    exemplar, n_iter, converged = _ap_messages(S.astype(np.float32), damping, max_iter,
                                               convergence_iter)
    centers = np.flatnonzero(exemplar)
    if not converged or centers.size == 0:
        raise ConvergenceError(
            f"Affinity propagation did not converge on {where} ({n} points) within "
            f"max_iter={max_iter} iterations at damping={damping}: raise `damping` "
            f"(e.g. to 0.95, must stay < 1) or `max_iter`")
    # sklearn's refinement: each cluster's exemplar becomes the member with the best
    # total similarity from the cluster's members, then points are reassigned.
    c = np.argmax(S[:, centers], axis=1)
    c[centers] = np.arange(centers.size)
    for k in range(centers.size):
        members = np.flatnonzero(c == k)
        centers[k] = members[np.argmax(S[np.ix_(members, members)].sum(axis=0))]
    c = np.argmax(S[:, centers], axis=1)
    c[centers] = np.arange(centers.size)
    labels = centers[c]
    centers = np.unique(labels)
    return centers, np.searchsorted(centers, labels), int(n_iter)


def median_similarity(X, random_state=0, n_pairs=PAIR_SAMPLE):
    """Median of ``-||x_i - x_j||^2`` over pairs ``i != j`` (a seeded sample of pairs if many).

    Parameters
    ----------
    X : (N, D) float

    Returns
    -------
    float
    """
    n = len(X)
    if n * (n - 1) // 2 <= n_pairs:
        i, j = np.triu_indices(n, 1)
    else:
        rng = np.random.default_rng(random_state)
        i = rng.integers(0, n, n_pairs)
        j = (i + rng.integers(1, n, n_pairs)) % n
    d = np.concatenate([((X[a] - X[b]) ** 2).sum(1)
                        for a, b in zip(np.array_split(i, 1 + len(i) // 5000),
                                        np.array_split(j, 1 + len(j) // 5000))])
    return -float(np.median(d))


def merge_consecutive(X, groups, threshold):
    """Merge runs of near-identical consecutive frames of the same clip.

    Parameters
    ----------
    X : (N, D) float
        Features in temporal order within each group.
    groups : (N,) int
        Clip number of each frame; a run never crosses clips.
    threshold : float
        A frame joins the current run if within ``threshold`` (feature units) of the run's
        first frame; 0 merges only exact duplicates.

    Returns
    -------
    unit : (N,) int
        Run number of each frame (0..U-1, runs in order).
    """
    n = len(X)
    unit = np.zeros(n, dtype=int)
    u, start = 0, 0
    t2 = threshold * threshold
    for j in range(1, n):
        if groups[j] != groups[start] or ((X[j] - X[start]) ** 2).sum() > t2:
            u += 1
            start = j
        unit[j] = u
    return unit


def _aggregate(X, members_of, weights=None):
    """Weight and mean of each unit's frames (``members_of``: unit number of each frame)."""
    n_units = int(members_of.max()) + 1
    w = np.ones(len(X)) if weights is None else weights
    weight = np.bincount(members_of, weights=w, minlength=n_units)
    mean = np.zeros((n_units, X.shape[1]))
    np.add.at(mean, members_of, X * w[:, None])
    return weight, mean / weight[:, None]


def select_exemplars(X, groups=None, preference=None, damping=0.9, max_iter=1000,
                     convergence_iter=15, max_exact=2000, chunk_size=1000, dedup_threshold=0.0,
                     oversegment=0.25, n_jobs=2, random_state=0):
    """Exemplar frames of ``X`` by Affinity Propagation, exact or staged (module docstring).

    Parameters
    ----------
    X : (N, D) float
        Finite features, frames of each clip consecutive and in time order.
    groups : (N,) int, optional
        Clip number of each frame (for merging consecutive duplicates); default one clip.
    preference : float, optional
        Absolute preference; default the median similarity.
    damping, max_iter, convergence_iter, random_state
        As in :class:`sklearn.cluster.AffinityPropagation`.
    max_exact : int
        Run dense AP directly when there are at most this many units.
    chunk_size : int
        Units per chunk in the staged path.
    dedup_threshold : float
        Merge consecutive frames closer than this times the feature spread; 0 disables.
    oversegment : float
        Chunk preferences are ``preference * chunk share * oversegment``: below 1, chunks
        find more (smaller) clusters than exact AP would, so that no real cluster is lost
        by being merged with a neighbour inside a chunk before the final stage.
    n_jobs : int
        Chunks run in this many threads (results do not depend on it).

    Returns
    -------
    exemplars : (K,) int
        Frame indices into ``X``, sorted.
    labels : (N,) int
        Nearest exemplar (0..K-1) of every frame.
    stats : dict
        ``method``, ``n_units``, ``n_chunks``, ``n_candidates``, ``n_iter`` (per stage),
        ``preference``.
    """
    X = np.asarray(X, dtype=float)
    n = len(X)
    groups = np.zeros(n, dtype=int) if groups is None else np.asarray(groups)
    if preference is None:
        preference = median_similarity(X, random_state)
    spread = np.sqrt(((X - X.mean(0)) ** 2).sum(1).mean())
    kw = dict(damping=damping, max_iter=max_iter, convergence_iter=convergence_iter,
              random_state=random_state)
    if dedup_threshold > 0:
        unit = merge_consecutive(X, groups, dedup_threshold * spread)
    else:
        unit = np.arange(n)
    weight, mean = _aggregate(X, unit)
    # Representative of each unit: its frame nearest the unit mean (a real frame).
    d = ((X - mean[unit]) ** 2).sum(1)
    order = np.lexsort((d, unit))
    first = np.r_[True, unit[order][1:] != unit[order][:-1]]
    rep = order[first]
    stats = {"n_frames": n, "n_units": len(rep), "preference": float(preference),
             "n_iter": [], "n_chunks": [], "n_candidates": []}
    cand, cw, cm = rep, weight, mean  # candidate frame ids, their weights and means
    rng = np.random.default_rng(random_state)
    while len(cand) > max_exact:
        perm = rng.permutation(len(cand))
        n_chunks = int(np.ceil(len(cand) / chunk_size))
        chunks = np.array_split(perm, n_chunks)

        def run_chunk(c, idx=None):
            idx = chunks[c]
            share = cw[idx].sum() / cw.sum()
            ex, lab, it = weighted_affinity_propagation(
                X[cand[idx]], preference * share * oversegment, cw[idx], cm[idx],
                where=f"chunk {c + 1}/{n_chunks}", **kw)
            w, m = _aggregate(cm[idx], lab, cw[idx])
            return cand[idx][ex], w, m, it

        # Chunks are independent (the AP kernel releases the GIL); results keep chunk order.
        with ThreadPoolExecutor(max_workers=max(1, min(n_jobs, n_chunks))) as pool:
            parts = list(pool.map(run_chunk, range(n_chunks)))
        cand = np.concatenate([p[0] for p in parts])
        cw = np.concatenate([p[1] for p in parts])
        cm = np.concatenate([p[2] for p in parts])
        stats["n_iter"].extend(p[3] for p in parts)
        stats["n_chunks"].append(n_chunks)
        stats["n_candidates"].append(len(cand))
    ex, _, it = weighted_affinity_propagation(X[cand], preference, cw, cm,
                                              where="the exemplar candidates"
                                              if stats["n_chunks"] else "all frames", **kw)
    stats["n_iter"].append(it)
    stats["method"] = "staged" if stats["n_chunks"] else ("merged" if len(rep) < n else "exact")
    exemplars = np.sort(cand[ex])
    labels = np.argmin(_sqdist(X, X[exemplars]), axis=1)
    labels[exemplars] = np.arange(len(exemplars))
    return exemplars, labels, stats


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
        Scale settings, see :func:`select_exemplars`.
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

    def get_params(self):
        """The hyperparameters (constructor arguments) as a dict."""
        return {k: getattr(self, k) for k in (
            "features", "n_components", "appearance_weight", "preference", "preference_factor",
            "damping", "max_iter", "convergence_iter", "max_exact", "chunk_size",
            "dedup_threshold", "oversegment", "n_jobs", "random_state")}


def identify_keyshapes(frames, **config):
    """Fit :class:`KeyShapes` with ``config`` (its parameters) on ``frames``; return it."""
    return KeyShapes(**config).fit(frames)


def save_keyshapes(path, keyshapes):
    """Write a fitted :class:`KeyShapes` as the key-shapes NPZ (module docstring), atomically."""
    from lipsync.atomic import save_npz

    ks = keyshapes
    meta = {"params": ks.get_params(), "stats": ks.stats_}
    save_npz(path, features=ks.keyshapes_, clip=ks.clip_.astype(str), frame=ks.frame_,
             time=ks.time_, canonical=ks.canonical_, mouth_crop=ks.mouth_crop_,
             crop_center=ks.crop_center_, crop_pixel_size=ks.crop_pixel_size_,
             cluster_size=ks.cluster_size_, mouth_opening=ks.mouth_opening_,
             neutral_index=np.asarray(ks.neutral_index_), feature_mean=ks.feature_mean_,
             feature_spread=np.asarray(ks.feature_spread_), preference=np.asarray(ks.preference_),
             params=np.asarray(json.dumps(meta, default=_jsonable)),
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
        ks.keyshapes_ = a["features"]
        ks.clip_ = a["clip"]
        ks.frame_ = a["frame"].astype(int)
        ks.time_ = a["time"]
        ks.canonical_ = a["canonical"]
        ks.mouth_crop_ = a["mouth_crop"]
        ks.crop_center_ = a["crop_center"]
        ks.crop_pixel_size_ = a["crop_pixel_size"]
        ks.cluster_size_ = a["cluster_size"]
        ks.mouth_opening_ = a["mouth_opening"]
        ks.neutral_index_ = int(a["neutral_index"])
        ks.feature_mean_ = a["feature_mean"]
        ks.feature_spread_ = float(a["feature_spread"])
        ks.preference_ = float(a["preference"])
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
        iterations, ``seconds``, ``peak_rss_gib``).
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
                       neutral_index=ks.neutral_index_, ap=dict(metrics["ap"], **ks.stats_))
    save_keyshapes(keyshapes_path, ks)
    if sheet is not None:
        from lipsync.contact_sheet import write_png

        write_png(sheet_path, sheet)
    if metrics is not None:
        from lipsync.atomic import write_text

        write_text(metrics_path, json.dumps(metrics, indent=2, default=_jsonable) + "\n")
    return ks
