"""NNLS blend fitting (Eq. 1), the per-clip weights table and the key-shape metrics."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.optimize import nnls

from lipsync.blendfit import fit_clip, load_weights, save_weights
from lipsync.keyshapes import keyshape_metrics
from lipsync.nnls import nnls_weights
from lipsync.errors import InputError


def test_reproduces_exact_convex_combinations():
    rng = np.random.default_rng(0)
    S = rng.normal(size=(7, 40))
    W = rng.dirichlet(np.full(7, 0.5), size=200)
    W[::5] = np.eye(7)[rng.integers(0, 7, size=40)]  # some frames are key-shapes themselves
    F = W @ S
    W_fit, residual = nnls_weights(F, S)
    assert_allclose(W_fit, W, atol=1e-9)
    assert_allclose(residual, 0.0, atol=1e-9)


@pytest.mark.parametrize("K,D", [(6, 30), (12, 5)])
def test_never_negative_and_matches_scipy(K, D):
    rng = np.random.default_rng(K)
    S = rng.normal(size=(K, D))
    F = rng.normal(size=(300, D)) * 2
    W, residual = nnls_weights(F, S)
    assert (W >= 0).all()
    for j in range(0, 300, 37):
        ref, rnorm = nnls(S.T, F[j])
        assert_allclose(residual[j], rnorm, rtol=1e-7, atol=1e-9)
        assert_allclose(np.linalg.norm(F[j] - W[j] @ S), rnorm, rtol=1e-7, atol=1e-9)
    assert_allclose(residual, np.linalg.norm(F - W @ S, axis=1))


def test_optimality_conditions():
    # KKT: gradient g = S (S^T w - f) is >= 0, and zero where w > 0.
    rng = np.random.default_rng(3)
    S = rng.normal(size=(8, 20))
    F = rng.normal(size=(50, 20))
    W, _ = nnls_weights(F, S)
    G = (W @ S - F) @ S.T
    assert (G > -1e-8).all()
    assert_allclose(G[W > 1e-10], 0.0, atol=1e-8)


def test_non_finite_rows_get_nan():
    rng = np.random.default_rng(4)
    S = rng.normal(size=(3, 6))
    F = rng.normal(size=(5, 6))
    F[1, 2] = np.nan
    F[3, 0] = np.inf
    W, residual = nnls_weights(F, S)
    assert np.isnan(W[[1, 3]]).all() and np.isnan(residual[[1, 3]]).all()
    assert np.isfinite(W[[0, 2, 4]]).all()


def test_error_dimension_mismatch():
    with pytest.raises(InputError, match="dimensions"):
        nnls_weights(np.zeros((2, 5)), np.ones((3, 4)))


class _FixedKeyShapes:
    """The part of a fitted KeyShapes that fit_clip uses, with identity features."""

    def __init__(self, S):
        self.keyshapes_ = S
        self.feature_spread_ = 2.0

    def transform(self, frames, clip="frames"):
        F = np.asarray(frames["features"], dtype=float).copy()
        ok = np.asarray(frames["valid"], bool)
        F[~ok] = np.nan
        return F, ok


def test_fit_clip_table_and_tsv_roundtrip(tmp_path):
    rng = np.random.default_rng(5)
    S = rng.normal(size=(4, 9))
    W = rng.dirichlet(np.ones(4), size=30)
    valid = np.ones(30, bool)
    valid[[0, 7]] = False
    frames = {"features": W @ S, "valid": valid, "time": np.arange(30) / 25}
    table = fit_clip(frames, _FixedKeyShapes(S))
    assert list(table.columns) == ["frame", "time", "w_0", "w_1", "w_2", "w_3", "residual",
                                   "relative_error"]
    weights = table[["w_0", "w_1", "w_2", "w_3"]].to_numpy()
    assert np.isnan(weights[[0, 7]]).all()
    assert_allclose(weights[valid], W[valid], atol=1e-9)
    assert_allclose(table["relative_error"], table["residual"] / 2.0)
    path = tmp_path / "clip.tsv"
    save_weights(path, table)
    back, Wb = load_weights(path)
    assert_array_equal(back["frame"], np.arange(30))
    assert_allclose(Wb, weights, rtol=1e-8, equal_nan=True)


def test_fit_clip_error_no_valid_frame():
    frames = {"features": np.zeros((3, 2)), "valid": np.zeros(3, bool), "time": np.arange(3.0)}
    with pytest.raises(InputError, match="s1_x.*no valid frame"):
        fit_clip(frames, _FixedKeyShapes(np.eye(2)), clip="s1_x")


def test_load_weights_error(tmp_path):
    path = tmp_path / "w.tsv"
    path.write_text("a\tb\n1\t2\n")
    with pytest.raises(InputError, match="w.tsv"):
        load_weights(path)


class _Trained(_FixedKeyShapes):
    def __init__(self, S, X):
        super().__init__(S)
        self.train_features_ = X
        self.n_keyshapes_ = len(S)
        self.feature_spread_ = float(np.sqrt(((X - X.mean(0)) ** 2).sum(1).mean()))


def test_metrics_on_exact_blends():
    rng = np.random.default_rng(6)
    S = rng.normal(size=(5, 12)) * 3
    X = rng.dirichlet(np.ones(5), size=400) @ S
    m = keyshape_metrics(_Trained(S, X))
    assert m["K"] == 5 and m["n_frames"] == 400
    assert m["ap"]["mean"] < 1e-8 and m["ap"]["p95"] < 1e-8
    assert_allclose(m["ap"]["mean_weight_sum"], 1.0, rtol=1e-8)
    assert m["pca"]["mean"] < 1e-8  # the blends lie in a 4-dimensional affine subspace
    assert m["kmeans"]["mean"] > m["ap"]["mean"]  # centroids sit inside the hull
    assert 0 <= m["ap"]["share_max_weight_ge_0_5"] <= 1
