"""Tests for lipsync.meshik.kernels and MeshIK's fused evaluation (energy, gradient) on small meshes."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lipsync.meshik import deformation as dg
from lipsync.meshik import kernels as kern
from lipsync.meshik import MeshIK
from test_meshik import grid, random_rotations


def test_rodrigues_series_and_trig_branches_agree_with_closed_forms():
    t = np.concatenate([[0.0, 1e-8, 1e-4, 0.1], np.linspace(0.3, np.sqrt(kern.SERIES_T2), 50),
                        np.sqrt(kern.SERIES_T2) * (1 + np.array([1e-12, 1e-6])), [1.0, 2.0, 3.1]])
    got = np.array([kern.rodrigues(v * v) for v in t])
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b, c = dg._rodrigues_coefficients(t)
    # the closed forms lose digits to cancellation for small t: compare there with high-order series
    ref = np.stack([a, b, c], axis=1)
    big = t > 0.05
    assert_allclose(got[big], ref[big], rtol=2e-14)
    t2 = t[~big] ** 2
    series = np.stack([1 - t2 / 6 + t2 ** 2 / 120, 0.5 - t2 / 24 + t2 ** 2 / 720,
                       1 / 6 - t2 / 120 + t2 ** 2 / 5040], axis=1)
    assert_allclose(got[~big], series, rtol=1e-15)


@pytest.fixture(scope="module", params=[40, 2 * kern.TRIANGLE_BLOCK + 37])
def random_blend(request):
    """Random examples with rotations up to 3 rad (both Rodrigues branches), random mesh data;
    40 triangles (one block of the kernels) or several blocks with a partial last one."""
    rng = np.random.default_rng(11)
    K, m, n, T = 5, request.param, 60, 7
    logs = random_rotations(rng, K * m, rng.uniform(0, 3.0, K * m)).reshape(K, m, 3)
    A = rng.normal(size=(K, m, 3, 3))
    S = np.eye(3) + 0.3 * (A + A.transpose(0, 1, 3, 2))
    B = np.linalg.qr(rng.normal(size=(m, 3, 2)))[0]
    P = S @ B
    Et = np.ascontiguousarray(np.concatenate([logs, P.reshape(K, m, 6)], axis=2).transpose(1, 0, 2))
    W = rng.uniform(-0.2, 0.8, size=(T, K))
    tri = np.stack([rng.choice(n, 3, replace=False) for _ in range(m)])
    g = rng.normal(size=(m, 2, 3))
    area = rng.uniform(0.5, 2.0, m)
    M = dg.nonlinear_blend(W, logs, S) @ B  # (T, m, 3, 2)
    return dict(logs=logs, S=S, B=B, Et=Et, W=W, tri=tri, g=g, area=area, M=M, n=n)


def blocks(d):
    """The fixture's examples and (padded) triangle arrays in the kernels' layout."""
    pad = kern.triangle_blocks
    return (kern.example_blocks(d["Et"]), pad(d["tri"]), pad(d["g"] * d["area"][:, None, None]), pad(d["g"]),
            pad(d["area"]))


def test_blend_rhs_matches_numpy_reference(random_blend):
    d = random_blend
    W, tri, area, M, n = d["W"], d["tri"], d["area"], d["M"], d["n"]
    coef = d["g"] * area[:, None, None]
    g0 = np.random.default_rng(12).normal(size=(n, 3))
    E2, tri_b, coef_b, _, area_b = blocks(d)
    rhs, fwf = kern.blend_rhs(E2, W, tri_b, coef_b, area_b, g0, np.empty((n, 3, len(W))))
    ref = np.einsum("v c, t -> v c t", g0, W.sum(1))
    for t in range(len(tri)):
        for l in range(3):
            ref[tri[t, l]] += np.einsum("j,fcj->cf", coef[t, :, l], M[:, t])
    assert_allclose(rhs, ref, rtol=1e-12, atol=1e-12)
    assert_allclose(fwf, np.einsum("t,ftcj,ftcj->f", area, M, M), rtol=1e-12)


@pytest.mark.parametrize("T", [1, 2, 3, 16, 17, 70])
def test_kernels_give_each_frame_the_same_result_whatever_the_frame_count(random_blend, T):
    """Calls of any frame count (frame slots 2..64, padded frames, and more frames than the
    largest slot count, split into several calls) agree with single frames."""
    d = random_blend
    n, K = d["n"], d["W"].shape[1]
    W = np.random.default_rng(17).uniform(-0.2, 0.8, size=(T, K))
    x = np.random.default_rng(18).normal(size=(n, 3, T))
    E2, tri, coef, g, area = blocks(d)
    g0 = np.random.default_rng(12).normal(size=(n, 3))
    rhs, fwf = kern.blend_rhs(E2, W, tri, coef, area, g0, np.empty((n, 3, T)))
    E, grad = kern.residual(E2, W, x, tri, g, area)
    for f in sorted({0, T // 2, T - 1}):
        rhs1, fwf1 = kern.blend_rhs(E2, W[f:f + 1], tri, coef, area, g0, np.empty((n, 3, 1)))
        E1, grad1 = kern.residual(E2, W[f:f + 1], x[:, :, f:f + 1].copy(), tri, g, area)
        assert_allclose(rhs[:, :, f], rhs1[:, :, 0], rtol=1e-13, atol=1e-13)
        assert_allclose(fwf[f], fwf1[0], rtol=1e-13)
        assert_allclose(E[f], E1[0], rtol=1e-13)
        assert_allclose(grad[f], grad1[0], rtol=1e-12, atol=1e-13)


def test_example_blocks_lay_out_components_by_block():
    rng = np.random.default_rng(19)
    ma, K, B = kern.TRIANGLE_BLOCK + 5, 3, kern.TRIANGLE_BLOCK
    Et = rng.normal(size=(ma, K, 9))
    E2 = kern.example_blocks(Et)
    assert E2.shape == (2, 9 * B, K)
    assert_allclose(E2[1, 4 * B + 2], Et[B + 2, :, 4])
    assert np.all(E2[1].reshape(9, B, K)[:, 5:] == 0)
    assert kern.triangle_blocks(np.ones((ma, 3), dtype=np.int64)).shape == (2 * B, 3)
    assert [kern.frame_slots(T) for T in (1, 2, 3, 9, 64)] == [2, 2, 4, 12, 64]
    with pytest.raises(ValueError, match="at most 64"):
        kern.frame_slots(65)


def test_residual_energy_and_gradient_match_numpy_reference(random_blend):
    d = random_blend
    W, tri, g, area, n = d["W"], d["tri"], d["g"], d["area"], d["n"]
    T = len(W)
    x = np.random.default_rng(13).normal(size=(n, 3, T))
    E2, tri_b, _, g_b, area_b = blocks(d)
    E, grad = kern.residual(E2, W, x, tri_b, g_b, area_b)
    Dx = np.einsum("mjl,mlcf->fmcj", g, x[tri])  # (T, m, 3, 2)
    M, dM = dg.nonlinear_blend(W, d["logs"], d["S"], with_jacobian=True)
    MB, dMB = M @ d["B"], np.einsum("tmkij,mjl->tmkil", dM, d["B"])
    res = Dx - MB
    assert_allclose(E, np.einsum("m,fmcj,fmcj->f", area, res, res), rtol=1e-12)
    assert_allclose(grad, np.einsum("m,fmkcj,fmcj->fk", area, dMB, res), rtol=1e-10, atol=1e-10)


def test_schur_terms_match_numpy_reference(random_blend):
    d = random_blend
    W, tri, g, area, n = d["W"], d["tri"], d["g"], d["area"], d["n"]
    T, K = W.shape
    coef = g * area[:, None, None]
    E2, tri_b, coef_b, _, area_b = blocks(d)
    init = np.random.default_rng(14).normal(size=(n, 3, K))
    jtj, gtwj = kern.schur_terms(kern.example_columns(E2), W, tri_b, coef_b, area_b, init)
    _, dM = dg.nonlinear_blend(W, d["logs"], d["S"], with_jacobian=True)
    dMB = np.einsum("tmkij,mjl->tmkil", dM, d["B"])  # (T, m, K, 3, 2)
    assert_allclose(jtj, np.einsum("m,tmkil,tmjil->tkj", area, dMB, dMB), rtol=1e-11, atol=1e-11)
    ref = np.repeat(init[:, None], T, axis=1)  # (n, T, 3, K)
    for t in range(len(tri)):
        for l in range(3):
            ref[tri[t, l]] += np.einsum("j,fkcj->fck", coef[t, :, l], dMB[:, t])
    assert_allclose(gtwj, ref, rtol=1e-11, atol=1e-11)


@pytest.fixture(scope="module")
def moving_anchor():
    """Grid whose examples also move the anchor (so the anchor terms of the gradient count)."""
    V, F = grid(7, 6, seed=3)
    rng = np.random.default_rng(14)
    X = [V]
    for k in range(3):
        A = np.eye(3) + 0.25 * rng.normal(size=(3, 3))
        X.append(V @ A.T + 0.2 * np.sin(V[:, [1, 2, 0]] * (k + 1)) + rng.normal(size=3))
    return MeshIK(V, F, np.stack(X), anchors=[0, 20])


def evaluation_case(mk, T, rng):
    """What MeshIK.solve hands its evaluations for 3 controls with random targets and
    weights: (system, W (T, K), base, D, fixed ids)."""
    K = mk.n_examples
    controls = np.array([5, 17, 33])
    anchors = np.setdiff1d(mk.anchors_, controls)
    fixed = np.concatenate([anchors, controls])
    D = np.zeros((K, len(fixed), 3))
    D[:, :len(anchors)] = mk._anchor_delta(anchors)
    base = np.concatenate([mk.rest_V[anchors][None].repeat(T, 0), rng.normal(size=(T, len(controls), 3))], axis=1)
    W = rng.uniform(0, 0.6, size=(T, K))
    return mk._system(fixed), W, base, D, fixed


def evaluate(mk, system, W, base, D, fixed):
    """Energy, half-gradient and mesh of every frame at W: both halves of an evaluation."""
    _, state = mk._energies(system, W, base, D, fixed)
    return mk._gradients(system, state, np.arange(len(W)), D, fixed)


def test_evaluate_energy_is_the_quadratic_form_and_gradient_is_exact(moving_anchor):
    mk = moving_anchor
    K = mk.n_examples
    system, W, base, D, fixed = evaluation_case(mk, 1, np.random.default_rng(15))
    E, grad, x = evaluate(mk, system, W, base, D, fixed)
    # the energy as the quadratic form x^T L x - 2 x^T r + sum a |F|^2 (over all triangles)
    rhs, _ = mk._rhs(W)
    M = dg.nonlinear_blend(W, mk.logs_, mk.stretch_)[0] @ mk.B[mk.active_]
    F_all = np.broadcast_to(W.sum() * mk.B, mk.B.shape).copy()
    F_all[mk.active_] = M
    fwf = np.einsum("m,mcj,mcj->", mk.tri_weight, F_all, F_all)
    X0 = x[:, :, 0]
    assert_allclose(E[0], np.sum(X0 * (mk.L @ X0)) - 2 * np.sum(X0 * rhs[:, :, 0]) + fwf, rtol=1e-10)
    # the gradient: minus half the derivative of the eliminated energy E(w)
    h = 1e-6
    fd = np.empty(K)
    for k in range(K):
        e = np.zeros((1, K))
        e[0, k] = h
        fd[k] = (evaluate(mk, system, W + e, base, D, fixed)[0][0]
                 - evaluate(mk, system, W - e, base, D, fixed)[0][0]) / (2 * h)
    assert_allclose(-2 * grad[0], fd, rtol=1e-6, atol=1e-7 * np.abs(fd).max())


def test_energy_from_the_half_solve_matches_the_residual_energy(moving_anchor):
    mk = moving_anchor
    system, W, base, D, fixed = evaluation_case(mk, 5, np.random.default_rng(21))
    E, grad, x = evaluate(mk, system, W, base, D, fixed)
    E_half, state = mk._energies(system, W, base, D, fixed)
    assert_allclose(E_half, E, rtol=1e-10)
    # finishing some frames of the state gives those frames of the full evaluation
    frames = np.array([4, 1])
    E_some, grad_some, x_some = mk._gradients(system, state, frames, D, fixed)
    assert_allclose(E_some, E[frames], rtol=1e-12)
    assert_allclose(grad_some, grad[frames], rtol=1e-10, atol=1e-14)
    assert_allclose(x_some, x[:, :, frames], rtol=1e-12, atol=1e-14)



def test_default_tolerance_lands_within_tolerance_of_tight_solution(moving_anchor):
    mk = moving_anchor
    rng = np.random.default_rng(16)
    w = np.clip(0.3 + 0.2 * rng.normal(size=(6, mk.n_examples)), 0, None)
    controls = np.array([5, 17, 33, 40])
    targets = mk.blend(w)[:, controls] + 0.01 * rng.normal(size=(6, 4, 3))  # not reachable exactly
    tight = mk.solve(controls, targets, tol=1e-12, max_iter=200, sequence=False, secant=False)
    fast = mk.solve(controls, targets)
    assert tight.converged.all() and fast.converged.all()
    assert np.abs(fast.weights - tight.weights).max() <= 1e-4
    assert np.all(fast.energy >= tight.energy * (1 - 1e-12))
    assert_allclose(fast.energy, tight.energy, rtol=1e-6)


def test_ridge_energy_gradient_and_model_are_exact(moving_anchor):
    from lipsync.meshik.energy import with_ridge

    mk = moving_anchor
    K = mk.n_examples
    rng = np.random.default_rng(17)
    system, W, base, D, fixed = evaluation_case(mk, 3, rng)
    prior = rng.uniform(0, 0.6, size=(3, K))
    rho = 0.7

    def energies(Wn, frames):
        return mk._energies(system, Wn, base[frames], D, fixed)

    def gradients(state, rows):
        return mk._gradients(system, state, rows, D, fixed)

    def model(Wn):
        return np.stack([np.eye(K) * (1.0 + i) for i in range(len(Wn))])

    r_energies, r_gradients, r_model = with_ridge(energies, gradients, model, prior, rho)

    def evaluate_ridge(Wn, frames):
        E0, state = r_energies(Wn, frames)
        E, g, x = r_gradients(state, np.arange(len(frames)))
        assert_allclose(E0, E, rtol=1e-10)
        return E, g

    frames = np.array([2, 0])  # the rows are frames 2 and 0: each row takes its own prior
    E, g = evaluate_ridge(W[frames], frames)
    plain_E, plain_g, _ = evaluate(mk, system, W[frames], base[frames], D, fixed)
    R = W[frames] - prior[frames]
    assert_allclose(E, plain_E + rho * (R * R).sum(axis=1), rtol=1e-12)
    h = 1e-6
    for row in range(2):
        fd = np.empty(K)
        for k in range(K):
            e = np.zeros((2, K))
            e[row, k] = h
            up, down = evaluate_ridge(W[frames] + e, frames)[0], evaluate_ridge(W[frames] - e, frames)[0]
            fd[k] = (up[row] - down[row]) / (2 * h)
        assert_allclose(-2 * g[row], fd, rtol=1e-6, atol=1e-7 * np.abs(fd).max())
    # the model gains the ridge's Hessian (half of it: the models are half-Hessians) exactly
    assert_allclose(r_model(W[:2]) - model(W[:2]), np.broadcast_to(rho * np.eye(K), (2, K, K)), rtol=0, atol=1e-15)
