"""Affinity Propagation: agreement with scikit-learn, the weighted objective, the staged path."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from lipsync.affinity import median_similarity, merge_consecutive, select_exemplars, weighted_affinity_propagation
from lipsync.errors import ConvergenceError


def shell_clusters(rng, n_clusters, n_per, dim, radius=0.05, sep=1.0):
    """Clusters whose exact centre is a member and the others lie on a shell around it,
    so the centre is the best exemplar of any subset containing it."""
    centres = rng.normal(scale=sep, size=(n_clusters, dim))
    d = rng.normal(size=(n_clusters, n_per - 1, dim))
    d *= radius / np.linalg.norm(d, axis=2, keepdims=True)
    points = np.concatenate([centres[:, None], centres[:, None] + d], axis=1)
    return centres, points.reshape(-1, dim)


def test_identical_across_runs():
    rng = np.random.default_rng(5)
    X = np.cumsum(rng.normal(size=(900, 6)), axis=0)
    a = select_exemplars(X, max_exact=200, chunk_size=150)
    b = select_exemplars(X, max_exact=200, chunk_size=150)
    assert_array_equal(a[0], b[0])
    assert_array_equal(a[1], b[1])


def test_matches_sklearn_affinity_propagation():
    from sklearn.cluster import AffinityPropagation

    rng = np.random.default_rng(1)
    X = np.concatenate([rng.normal(m, 0.6, size=(40, 6)) for m in (0, 3, 6)])
    pref = median_similarity(X)
    ours, labels, _ = weighted_affinity_propagation(X, pref, damping=0.9)
    ref = AffinityPropagation(damping=0.9, max_iter=1000, preference=pref, random_state=0)
    ref.fit(X)
    assert_array_equal(ours, np.sort(ref.cluster_centers_indices_))
    assert_array_equal(ours[labels], ref.cluster_centers_indices_[ref.labels_])


def test_weighted_ap_finds_weighted_optimum():
    # Points standing for many frames (weights) around a mean other than themselves: the
    # exemplars must be the brute-force optimum of sum_i w_i ||m_i - x_e(i)||^2 - p K.
    from itertools import combinations

    rng = np.random.default_rng(2)
    X = np.concatenate([rng.normal(m, 0.4, size=(4, 2)) for m in (0.0, 3.0)])
    means = X + rng.normal(scale=0.2, size=X.shape)
    weights = rng.uniform(1, 20, size=len(X))
    pref = -8.0

    def cost(ex):
        d = ((means[:, None] - X[None, list(ex)]) ** 2).sum(2)
        return (weights * d.min(1)).sum() - pref * len(ex)

    best = min((c for k in range(1, 5) for c in combinations(range(len(X)), k)), key=cost)
    ex, _, _ = weighted_affinity_propagation(X, pref, weights, means)
    assert_allclose(cost(ex), cost(best))
    assert_array_equal(ex, best)
    plain, _, _ = weighted_affinity_propagation(X, pref)
    assert not np.array_equal(plain, ex)  # the weights matter on this data


def test_staged_path_agrees_with_exact():
    rng = np.random.default_rng(3)
    centres, X = shell_clusters(rng, 8, 60, 10, radius=0.2)
    X = X[rng.permutation(len(X))]
    ex_exact, lab_exact, st_exact = select_exemplars(X, max_exact=1000)
    ex_staged, lab_staged, st_staged = select_exemplars(X, max_exact=100, chunk_size=80)
    assert st_exact["method"] == "exact" and st_staged["method"] == "staged"
    assert st_staged["n_chunks"][0] == 6
    assert_array_equal(ex_staged, ex_exact)
    assert_array_equal(lab_staged, lab_exact)
    assert_allclose(np.sort(X[ex_exact], axis=0), np.sort(centres, axis=0))


def test_merged_duplicates_agree_with_exact():
    rng = np.random.default_rng(4)
    _, U = shell_clusters(rng, 6, 20, 8, radius=0.2)
    U = U[rng.permutation(len(U))]
    X = np.repeat(U, 3, axis=0)  # every frame held for three frames
    groups = np.repeat(np.arange(4), len(X) // 4)
    ex_exact, _, _ = select_exemplars(X, groups)
    ex_merged, _, st = select_exemplars(X, groups, dedup_threshold=1e-6)
    assert st["method"] == "merged" and st["n_units"] == len(U)
    assert_allclose(np.unique(X[ex_merged], axis=0), np.unique(X[ex_exact], axis=0))


def test_merge_consecutive_respects_clips_and_threshold():
    X = np.array([[0.0], [0.05], [0.3], [0.31], [0.31], [0.31]])
    groups = np.array([0, 0, 0, 0, 1, 1])
    assert_array_equal(merge_consecutive(X, groups, 0.1), [0, 0, 1, 1, 2, 2])
    assert_array_equal(merge_consecutive(X, groups, 0.0), [0, 1, 2, 3, 4, 4])


def test_error_ap_not_converging():
    rng = np.random.default_rng(14)
    X = np.cumsum(rng.normal(size=(300, 5)), axis=0)
    with pytest.raises(ConvergenceError, match="raise `damping`.*or `max_iter`"):
        select_exemplars(X, max_iter=20)
