"""Affinity Propagation at scale: exact, weighted, and staged over chunks.

Affinity Propagation (Frey & Dueck 2007) picks exemplars among points with the similarity
``s(i, k) = -||x_i - x_k||^2`` and one preference for every point; K is whatever AP finds.
The message passing is scikit-learn's (same updates, damping, convergence test, tie noise
and final refinement; the exemplars agree with :func:`sklearn.cluster.affinity_propagation`
in the tests) fused into a numba kernel with float32 messages and no full-matrix
temporaries; numba caches the compiled kernel on disk (the first call in a fresh environment
compiles it). Dense AP needs O(N^2) time and memory, so for more than ``max_exact`` points
:func:`select_exemplars` runs in two (or more) stages:

1. *Merge near-duplicate consecutive points* (optional, ``dedup_threshold > 0``): within a
   group (a clip of frames), runs of points closer than ``dedup_threshold * spread`` to the
   run's first point become one unit of weight ``n`` (``spread``: root mean squared distance
   to the mean).
2. *Chunks:* the units are split by a seeded random permutation into chunks of about
   ``chunk_size``; AP runs on each chunk with the preference scaled by the chunk's share of
   the points, and its exemplars become candidates that stand for their whole cluster.
3. *Weighted AP on the candidates:* each candidate ``k`` stands for ``w_k`` points with mean
   ``m_k``; its similarity row is ``s(k, e) = -w_k ||m_k - x_e||^2`` and its diagonal
   ``p - w_k ||m_k - x_k||^2``. Up to a constant per row this is exactly the AP objective
   (sum over the original points of the similarity to their exemplar, plus ``p`` per
   exemplar) restricted to candidate exemplars, so stage 3 approximates exact AP instead of
   over-counting the candidates. Repeated while the candidates exceed ``max_exact``.

Defaults (``python -m lipsync.bench keyshapes``, which records K, errors and CPU times):
``chunk_size=1000`` and ``oversegment=0.25``; against exact AP on 4,000 GRID frames the
staged path's NNLS error was within 4 % (preference factor 30: 0.386 vs 0.372, K 8 vs 9;
factor 5: 0.260 vs 0.264, K 35 vs 32). Few exemplars are the *same* frames (2 of 9, 8 of 32):
on a continuum of mouth shapes many frames are equally good exemplars. Merging
near-duplicates is off by default: at 0.1 x spread it removed only 8 % of the GRID frames.

Non-convergence at any stage raises :class:`lipsync.errors.ConvergenceError` naming
``damping`` and ``max_iter``.
"""

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from lipsync.errors import ConvergenceError

#: Pairs sampled by :func:`median_similarity` when there are more.
PAIR_SAMPLE = 50_000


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
