"""Tests for lipsync.meshik.deformation and lipsync.meshik.energy (synthetic meshes and the ICT-FaceKit head)."""

import os

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lipsync.errors import ConvergenceError, InputError
from lipsync.meshik import MeshIK
from lipsync.meshik import deformation as dg
from lipsync.meshik.gauss_newton import bfgs_update


# -- synthetic meshes ---------------------------------------------------------------------
def bar(length=10.0, half=0.5, stations=41):
    """Closed square tube along x, centred at the origin, meshed with triangles."""
    xs = np.linspace(-length / 2, length / 2, stations)
    corners = [(-half, -half), (half, -half), (half, half), (-half, half)]
    V = np.array([(x, y, z) for x in xs for (y, z) in corners])
    F = []
    for i in range(stations - 1):
        for c in range(4):
            a, b = 4 * i + c, 4 * i + (c + 1) % 4
            F += [(a, b, b + 4), (a, b + 4, a + 4)]
    e = 4 * (stations - 1)
    F += [(0, 2, 1), (0, 3, 2), (e, e + 1, e + 2), (e, e + 2, e + 3)]
    return V, np.array(F)


def bend(V, theta, length=10.0):
    """Bend a bar along x into an arc of total angle theta (about z), middle fixed."""
    rho = length / theta
    phi = V[:, 0] / rho
    centre = np.stack([rho * np.sin(phi), rho * (1 - np.cos(phi)), 0 * phi], 1)
    normal = np.stack([-np.sin(phi), np.cos(phi), 0 * phi], 1)
    return centre + V[:, 1:2] * normal + V[:, 2:3] * np.array([0.0, 0.0, 1.0])


def grid(nx=9, ny=7, seed=0):
    """Jittered open grid in the xy-plane with a vertex at the origin (one boundary)."""
    rng = np.random.default_rng(seed)
    xs, ys = np.linspace(-2, 2, nx), np.linspace(-1.5, 1.5, ny)
    V = np.array([(x, y, 0.0) for y in ys for x in xs])
    inner = (np.abs(V[:, 0]) < 1.9) & (np.abs(V[:, 1]) < 1.4) & (np.linalg.norm(V, axis=1) > 0)
    V[inner, :2] += rng.uniform(-0.08, 0.08, size=(inner.sum(), 2))
    V[:, 2] = 0.2 * np.sin(V[:, 0]) * np.cos(V[:, 1])
    F = []
    for j in range(ny - 1):
        for i in range(nx - 1):
            a = j * nx + i
            F += [(a, a + 1, a + nx + 1), (a, a + nx + 1, a + nx)]
    return V, np.array(F)


def rotation(axis, angle):
    axis = np.asarray(axis, float)
    return dg.rotation_exp(axis / np.linalg.norm(axis) * angle)


def random_rotations(rng, count, angles):
    axes = rng.normal(size=(count, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return axes * np.asarray(angles)[:, None]


# -- rotations, polar decomposition ---------------------------------------------------------
def test_log_exp_round_trip_including_near_half_turn():
    rng = np.random.default_rng(0)
    angles = np.concatenate([rng.uniform(0, np.pi, 200), [0.0, 1e-12, 1e-7, 1e-5, 2e-4],
                             np.pi - rng.uniform(0, 1e-4, 50), [np.pi - 1e-9]])
    r = random_rotations(rng, len(angles), angles)
    R = dg.rotation_exp(r)
    assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    back = dg.rotation_log(R)
    assert_allclose(dg.rotation_exp(back), R, atol=1e-12)
    # principal branch: the rotation vector itself comes back (angles < pi)
    assert_allclose(back, r, atol=1e-7)
    assert_allclose(np.linalg.norm(back, axis=1), angles, atol=1e-7)


def test_log_of_exact_half_turn_and_identity():
    R = np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0]), rotation([1, 1, 0], np.pi)])
    back = dg.rotation_log(R)
    assert_allclose(np.linalg.norm(back, axis=1), [0, np.pi, np.pi], atol=1e-12)
    assert_allclose(dg.rotation_exp(back), R, atol=1e-12)


def test_consistent_logs_across_examples_near_half_turn():
    axis = np.array([0.0, 0.0, 1.0])
    # 179 deg and 181 deg about z: principal logs point in opposite directions
    R = np.stack([rotation(axis, np.radians(179))[None], rotation(axis, np.radians(181))[None]])
    logs = dg.rotation_log(R)
    assert logs[0, 0, 2] > 0 > logs[1, 0, 2]
    fixed = dg.consistent_logs(logs)
    assert_allclose(dg.rotation_exp(fixed), R, atol=1e-12)
    half = dg.rotation_exp(0.5 * fixed[0] + 0.5 * fixed[1])
    assert_allclose(half, rotation(axis, np.pi)[None], atol=1e-12)
    # small rotations keep the principal branch
    small = dg.rotation_log(np.stack([rotation(axis, 0.3)[None], rotation(-axis, 3.1)[None]]))
    assert_allclose(dg.consistent_logs(small)[0], small[0])


def test_polar_decomposition_batched_and_degenerate():
    rng = np.random.default_rng(1)
    T = rng.normal(size=(100, 3, 3))
    T[:10, :, 2] = 0.0  # rank 2
    T[10:15] = np.outer([1.0, 2, 3], [0.5, -1, 2])  # rank 1
    R, S = dg.polar(T)
    assert_allclose(R @ S, T, atol=1e-12)
    assert_allclose(S, S.transpose(0, 2, 1), atol=1e-12)
    assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    pos = np.linalg.det(T) > 0
    assert np.all(np.linalg.eigvalsh(S[pos]) > -1e-12)  # proper T: S positive semi-definite


def test_gradient_operator_reproduces_affine_maps():
    V, F = bar(stations=6)
    B, N, Einv, area = dg.triangle_frames(V, F)
    G = dg.gradient_operator(F, dg.gradient_coefficients(Einv), len(V))
    rng = np.random.default_rng(2)
    A = rng.normal(size=(3, 3))
    x = V @ A.T + rng.normal(size=3)
    assert_allclose(dg.deformation_gradients(G, x), A @ B, atol=1e-12)
    assert_allclose(dg.deformation_gradients(G, x, B), A @ B @ B.transpose(0, 2, 1), atol=1e-12)
    assert_allclose(area.sum(), 4 * 10.0 + 2 * 1.0)


def test_blend_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    K, m = 4, 30
    logs = random_rotations(rng, K * m, rng.uniform(0, 3.0, K * m)).reshape(K, m, 3)
    A = rng.normal(size=(K, m, 3, 3))
    S = np.eye(3) + 0.3 * (A + A.transpose(0, 1, 3, 2))
    w = rng.uniform(0, 0.6, size=(5, K))
    _, dM = dg.nonlinear_blend(w, logs, S, with_jacobian=True)
    h = 1e-6
    for k in range(K):
        e = np.zeros(K)
        e[k] = h
        fd = (dg.nonlinear_blend(w + e, logs, S) - dg.nonlinear_blend(w - e, logs, S)) / (2 * h)
        assert_allclose(dM[:, :, k], fd, atol=1e-7)
    # (the kernels' derivatives are checked against this reference in test_meshik_kernels)


# -- MeshIK on synthetic meshes ------------------------------------------------------------
@pytest.fixture(scope="module")
def bent_bar():
    V, F = bar()
    X = np.stack([V, bend(V, np.pi / 2), bend(V, -np.pi / 2)])
    middle = np.nonzero(np.abs(V[:, 0]) < 1e-9)[0]
    return V, F, X, MeshIK(V, F, X, anchors=middle)


def test_one_hot_weights_reproduce_examples(bent_bar):
    V, F, X, mk = bent_bar
    out = mk.blend(np.eye(3))
    for k in range(3):
        assert np.abs(out[k] - X[k]).max() / np.abs(X[k]).max() <= 1e-6


@pytest.mark.parametrize("area_weighted", [True, False])
def test_one_hot_reproduces_random_smooth_examples_up_to_translation(area_weighted):
    V, F = grid()
    rng = np.random.default_rng(4)
    X = [V]
    for _ in range(3):
        A = np.eye(3) + 0.3 * rng.normal(size=(3, 3))
        X.append(V @ A.T + 0.3 * np.sin(V[:, [1, 2, 0]] * rng.uniform(1, 2, 3)) + rng.normal(size=3))
    X = np.stack(X)
    mk = MeshIK(V, F, X, anchors=[5], area_weighted=area_weighted)
    out = mk.blend(np.eye(4))
    for k in range(4):
        rel = np.abs(out[k] - X[k]).max() / np.abs(X[k] - X[k].mean(0)).max()
        assert rel <= 1e-6


def test_half_blend_of_bends_stays_straight_and_long_while_linear_shortens(bent_bar):
    V, F, X, mk = bent_bar
    w = [[0.0, 0.5, 0.5]]
    ends = lambda P: np.linalg.norm(P[-4:].mean(0) - P[:4].mean(0))  # noqa: E731
    x = mk.blend(w)[0]
    assert abs(ends(x) - 10.0) <= 0.01 * 10.0
    centres = x.reshape(-1, 4, 3).mean(axis=1)
    axis = (centres[-1] - centres[0]) / np.linalg.norm(centres[-1] - centres[0])
    off = centres - centres[0] - np.outer((centres - centres[0]) @ axis, axis)
    assert np.linalg.norm(off, axis=1).max() <= 0.01 * 10.0  # straight
    lin = mk.linear_blend(w)[0]
    assert ends(lin) < 0.95 * 10.0  # the linear blend shortens the bar (to ~9.0)


def test_rotation_examples_blend_to_intermediate_rotation():
    V, F = grid()
    z = np.array([0.0, 0.0, 1.0])
    X = np.stack([V @ rotation(z, np.radians(a)).T for a in (0, 60, 120)])
    mk = MeshIK(V, F, X, anchors=[0])
    x = mk.blend([[0.0, 0.5, 0.5]])[0]
    expect = V @ rotation(z, np.radians(90)).T
    # up to the pinned translation
    assert_allclose(x - x.mean(0), expect - expect.mean(0), atol=1e-8)


@pytest.fixture(scope="module")
def rotated_grid():
    V, F = grid()
    origin = int(np.argmin(np.linalg.norm(V, axis=1)))
    assert np.linalg.norm(V[origin]) == 0
    X = np.stack([V] + [V @ rotation(a, 0.7).T for a in np.eye(3)])
    return V, F, X, origin, MeshIK(V, F, X, anchors=[origin])


def test_meshik_recovers_weights_of_rigid_blends(rotated_grid):
    V, F, X, origin, mk = rotated_grid
    w = np.array([[0.3, 0.2, 0.4, 0.1], [0.0, 1.0, 0.0, 0.0], [0.6, -0.2, 0.3, 0.3]])
    truth = mk.blend(w)
    controls = np.array([3, 17, 30, 44, 58])
    res = mk.solve(controls, truth[:, controls], tol=1e-10)
    assert res.converged.all()
    assert res.control_error.max() <= 1e-9
    assert_allclose(res.points[:, controls], truth[:, controls], atol=1e-9)
    assert_allclose(res.weights, w, atol=1e-6)
    assert_allclose(res.points, truth, atol=1e-6)
    assert np.all(res.iterations >= 1)


def test_meshik_warm_start_and_no_points(rotated_grid):
    V, F, X, origin, mk = rotated_grid
    w = np.array([[0.25, 0.25, 0.25, 0.25]])
    controls = np.array([3, 30, 58])
    target = mk.blend(w)[:, controls]
    res = mk.solve(controls, target, w0=w + 0.01, tol=1e-10, return_points=False)
    assert res.points is None
    assert_allclose(res.weights, w, atol=1e-6)


def smooth_weights(T, K, seed):
    """Smooth random weight trajectories (T, K) around 1/K, consecutive frames close."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T)[:, None]
    phase, freq = rng.uniform(0, 2 * np.pi, K), rng.uniform(0.5, 2.0, K)
    return 1.0 / K + 0.25 * np.sin(2 * np.pi * freq * t + phase)


def test_sequence_path_matches_reference_path_on_small_mesh(rotated_grid):
    V, F, X, origin, mk = rotated_grid
    w = smooth_weights(12, 4, seed=5)
    w[7] = [0.1, 0.6, -0.1, 0.4]  # a jump: the previous frame's solution is a poor start here
    truth = mk.blend(w)
    controls = np.array([3, 17, 30, 44, 58])
    ref = mk.solve(controls, truth[:, controls], tol=1e-11, sequence=False, secant=False)
    for chunk in (1, 3, 8):
        fast = mk.solve(controls, truth[:, controls], tol=1e-11, chunk=chunk)
        assert fast.converged.all()
        assert_allclose(fast.weights, ref.weights, atol=1e-7)
        assert_allclose(fast.points, ref.points, atol=1e-7)
        assert_allclose(fast.energy, ref.energy, atol=1e-12)
    # secant updates without the sequence, and the sequence without them, agree too
    for kw in (dict(sequence=False), dict(secant=False)):
        other = mk.solve(controls, truth[:, controls], tol=1e-11, **kw)
        assert_allclose(other.weights, ref.weights, atol=1e-7)


@pytest.mark.parametrize("sequence", [True, False])
def test_solve_threads_follow_the_same_path(rotated_grid, sequence):
    V, F, X, origin, mk = rotated_grid
    w = smooth_weights(13, 4, seed=8)
    truth = mk.blend(w)
    controls = np.array([3, 17, 30, 44, 58])
    # sequence=True: the frames are cut into chunk * threads segments, however the threads
    # share them out
    one = mk.solve(controls, truth[:, controls], chunk=6, sequence=sequence, threads=1)
    for threads, chunk in ((2, 3), (3, 2), (6, 1)):
        many = mk.solve(controls, truth[:, controls], chunk=chunk if sequence else 4, sequence=sequence,
                        threads=threads)
        assert np.array_equal(many.iterations, one.iterations)
        assert_allclose(many.weights, one.weights, rtol=0, atol=1e-12)
        assert_allclose(many.points, one.points, rtol=0, atol=1e-12)
        assert_allclose(many.energy, one.energy, rtol=1e-8, atol=1e-18)


def test_solve_frames_on_their_own_do_not_depend_on_the_lanes(rotated_grid):
    # sequence=False: a lane that finishes a frame early takes its next one while the others
    # iterate; each frame's path must not depend on which frames share its evaluations
    V, F, X, origin, mk = rotated_grid
    w = smooth_weights(13, 4, seed=9)
    truth = mk.blend(w)
    controls = np.array([3, 17, 30, 44, 58])
    alone = mk.solve(controls, truth[:, controls], chunk=1, sequence=False, threads=1)
    for chunk in (3, 13):
        shared = mk.solve(controls, truth[:, controls], chunk=chunk, sequence=False, threads=1)
        assert np.array_equal(shared.iterations, alone.iterations)
        assert_allclose(shared.weights, alone.weights, rtol=0, atol=1e-12)
        assert_allclose(shared.energy, alone.energy, rtol=1e-8, atol=1e-18)
    assert len(np.unique(alone.iterations)) > 1  # the lanes do finish at different times


def test_solve_stops_at_max_iter(rotated_grid):
    V, F, X, origin, mk = rotated_grid
    w = smooth_weights(6, 4, seed=10)
    truth = mk.blend(w)
    controls = np.array([3, 17, 30, 44, 58])
    res = mk.solve(controls, truth[:, controls], max_iter=1, tol=1e-14)
    assert np.all(res.iterations <= 1) and not res.converged.all()
    with pytest.raises(ConvergenceError, match="did not converge in 1 iterations"):
        mk.solve(controls, truth[:, controls], max_iter=1, tol=1e-14, raise_on_failure=True)
    none = mk.solve(controls, truth[:, controls], max_iter=0, w0=w)
    assert np.all(none.iterations == 0) and not none.converged.any()
    assert_allclose(none.weights, w)


def test_bfgs_update_satisfies_secant_equation_and_skips_negative_curvature():
    rng = np.random.default_rng(6)
    A = rng.normal(size=(3, 5, 5))
    H = A @ A.transpose(0, 2, 1) + 5 * np.eye(5)
    s = rng.normal(size=(3, 5))
    M = rng.normal(size=(3, 5, 5))
    y = np.einsum("tkl,tl->tk", M @ M.transpose(0, 2, 1) + np.eye(5), s)  # s . y > 0
    y[2] = -s[2]  # negative curvature: no update
    Hn = bfgs_update(H, s, y)
    assert_allclose(np.einsum("tkl,tl->tk", Hn[:2], s[:2]), y[:2], rtol=1e-10, atol=1e-10)
    assert_allclose(Hn, Hn.transpose(0, 2, 1), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(Hn[:2]) > 0)  # stays positive definite
    assert_allclose(Hn[2], H[2])


def test_blend_threads_and_chunks_give_identical_meshes(bent_bar):
    V, F, X, mk = bent_bar
    w = smooth_weights(9, 3, seed=7)
    one = mk.blend(w, chunk=2, threads=1)
    assert np.array_equal(mk.blend(w, chunk=2, threads=2), one)
    assert_allclose(mk.blend(w), one, atol=1e-12)


def test_components_without_anchor_are_auto_anchored_or_rejected():
    V1, F1 = grid(5, 4)
    V = np.concatenate([V1, V1 + [10.0, 0, 0]])
    F = np.concatenate([F1, F1 + len(V1)])
    X = np.stack([V, V * 1.1])
    mk = MeshIK(V, F, X, anchors=[0])
    assert mk.n_components_ == 2
    assert_allclose(mk.auto_anchors_, [len(V1)])
    assert_allclose(mk.blend([[0.0, 1.0]])[0], X[1], atol=1e-9)
    with pytest.raises(InputError, match="no anchor"):
        MeshIK(V, F, X, anchors=[0], auto_anchor=False)
    # a control on the second component releases its auto-anchor, and a control may be an anchor
    controls = [0, 7, len(V1) + 3, len(V1) + 9]
    res = mk.solve(controls, X[1][controls][None], tol=1e-10)
    assert_allclose(res.points[0], X[1], atol=1e-8)  # (weights are not unique here)


# -- bad input --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small():
    V, F = grid(5, 4)
    return V, F, np.stack([V, V * 1.2])


def test_error_example_vertex_count_differs(small):
    V, F, X = small
    with pytest.raises(InputError, match="examples have 19 vertices, the rest mesh has 20"):
        MeshIK(V, F, X[:, :-1], anchors=[0])


def test_error_degenerate_rest_triangle(small):
    V, F, X = small
    V = V.copy()
    V[1] = 0.5 * (V[0] + V[2])
    F2 = np.concatenate([F, [[0, 1, 2]]])  # vertices 0, 1, 2 are now collinear
    with pytest.raises(InputError, match="1 degenerate"):
        MeshIK(V, F2, np.stack([V, V]), anchors=[0])


def test_error_nan_positions(small):
    V, F, X = small
    Vn = V.copy()
    Vn[3, 1] = np.nan
    with pytest.raises(InputError, match="rest mesh contains NaN"):
        MeshIK(Vn, F, X, anchors=[0])
    Xn = X.copy()
    Xn[1, 4, 0] = np.nan
    with pytest.raises(InputError, match="example 1 contains NaN"):
        MeshIK(V, F, Xn, anchors=[0])
    mk = MeshIK(V, F, X, anchors=[0])
    with pytest.raises(InputError, match="targets contains NaN"):
        mk.solve([5], np.full((1, 1, 3), np.nan))
    with pytest.raises(InputError, match="weights contains NaN"):
        mk.blend([[np.nan, 1.0]])


def test_error_control_ids_out_of_range(small):
    V, F, X = small
    mk = MeshIK(V, F, X, anchors=[0])
    with pytest.raises(InputError, match="control vertex ids must be in 0..19"):
        mk.solve([5, 20], np.zeros((1, 2, 3)))
    with pytest.raises(InputError, match="duplicates"):
        mk.solve([5, 5], np.zeros((1, 2, 3)))


def test_error_no_anchor(small):
    V, F, X = small
    with pytest.raises(InputError, match="no anchor vertex"):
        MeshIK(V, F, X, anchors=[])


def test_error_weights_shape(small):
    V, F, X = small
    mk = MeshIK(V, F, X, anchors=[0], name="char.obj")
    with pytest.raises(InputError, match=r"char.obj: weights must have shape \(T, 2\)"):
        mk.blend(np.ones((3, 5)))


def test_bench_reads_the_stolen_cpu_time(tmp_path):
    from lipsync.bench.meshik import machine_jiffies

    stat = tmp_path / "stat"
    stat.write_text("cpu  100 5 20 300 7 0 3 65 0 0\ncpu0 50 2 10 150 3 0 1 30 0 0\n")
    assert machine_jiffies(stat) == (65, 500)
    assert machine_jiffies(tmp_path / "absent") is None
    stat.write_text("intr 1 2 3 4 5 6 7 8 9\n")
    assert machine_jiffies(stat) is None


def test_bench_records_the_machine(tmp_path):
    from lipsync.bench.meshik import machine

    (tmp_path / "cpuinfo").write_text("processor\t: 0\nmodel name\t: Some CPU @ 2GHz\n")
    for i, (level, kind, size) in enumerate([("1", "Data", "32K"), ("2", "Unified", "512K")]):
        index = tmp_path / "cache" / f"index{i}"
        index.mkdir(parents=True)
        for name, value in (("level", level), ("type", kind), ("size", size)):
            (index / name).write_text(value + "\n")
    (tmp_path / "cache" / "index9").mkdir()  # unreadable entries are left out
    info = machine(tmp_path / "cpuinfo", tmp_path / "cache")
    assert info == {"cpus": os.cpu_count(), "model": "Some CPU @ 2GHz", "cache_L1_data": "32K",
                    "cache_L2_unified": "512K"}
    assert machine(tmp_path / "absent", tmp_path / "absent") == {"cpus": os.cpu_count()}


# -- real data: the ICT-FaceKit face area -------------------------------------------------------
@pytest.fixture(scope="module")
def ict_face(ict_dir):
    from lipsync.bench.meshik import face_area, load_ict

    V, F, X, rigid, landmarks = load_ict(ict_dir)
    V, F, X = face_area(V, F, X)
    moved = np.abs(X - V).max(axis=(0, 2))
    mk = MeshIK(V, F, X, anchors=np.nonzero(moved < 1e-3)[0])
    controls = np.setdiff1d(np.unique(np.concatenate([landmarks[48:68], landmarks[3:14]])), mk.anchors_)
    return mk, controls


def test_ict_one_hot_and_zero_area_example_triangles(ict_face):
    mk, controls = ict_face
    pick = [1, 11, 12]  # jawOpen, mouthStretch_R, mouthUpperUp_R (the last two hold zero-area triangles)
    out = mk.blend(np.eye(mk.n_examples)[pick])
    for i, k in enumerate(pick):
        ref = mk.examples[k]
        assert np.abs(out[i] - ref).max() / np.abs(ref).max() <= 1e-6


def test_ict_meshik_recovers_examples_and_is_optimal_on_blends(ict_face):
    mk, controls = ict_face
    K = mk.n_examples
    w = np.zeros((3, K))
    w[0, 1] = 1.0  # jawOpen alone: zero residual at the truth, so MeshIK must find it
    w[1, 9] = 1.0  # mouthSmile_L
    w[2, [0, 1, 9]] = [0.4, 0.3, 0.3]  # a mixed frame
    truth = mk.blend(w)
    res = mk.solve(controls, truth[:, controls], tol=1e-7, max_iter=40)
    assert res.converged.all()
    assert res.control_error.max() <= 1e-8
    assert_allclose(res.weights[:2], w[:2], atol=2e-3)
    assert np.abs(res.points[:2] - truth[:2]).max() <= 1e-3  # cm
    # mixed frame: the blend is not integrable, so MeshIK's minimum lies near (not at) the truth
    assert np.abs(res.weights[2] - w[2]).max() <= 0.3
    assert np.linalg.norm(res.points[2] - truth[2], axis=1).max() <= 0.1  # 1 mm


def test_ict_fast_path_matches_reference_path(ict_face):
    from lipsync.bench.meshik import weight_trajectories

    mk, controls = ict_face
    w = weight_trajectories(6, mk.n_examples, seed=3)
    targets = mk.blend(w)[:, controls]
    kw = dict(tol=1e-6, max_iter=100)  # plain Gauss-Newton needs 69 iterations on frame 4
    ref = mk.solve(controls, targets, sequence=False, secant=False, **kw)
    fast = mk.solve(controls, targets, chunk=2, **kw)  # two segments of three frames
    assert ref.converged.all() and fast.converged.all()
    assert np.abs(fast.weights - ref.weights).max() <= 2e-5
    assert np.linalg.norm(fast.points - ref.points, axis=2).max() <= 2e-5  # cm
    assert np.all(np.abs(fast.energy - ref.energy) <= 1e-7 * np.median(ref.energy))


# -- the ridge toward a prior (solve's strength) ------------------------------------------------
def _noisy_targets(mk, w, controls, seed):
    rng = np.random.default_rng(seed)
    return mk.blend(w)[:, controls] + 0.05 * rng.normal(size=(len(w), len(controls), 3))


def test_strength_zero_is_the_plain_energy_exactly(rotated_grid):
    V, F, X, origin, mk = rotated_grid
    w = smooth_weights(7, 4, seed=11)
    controls = np.array([3, 17, 30, 44, 58])
    targets = _noisy_targets(mk, w, controls, 12)
    plain = mk.solve(controls, targets, w0=w)
    zero = mk.solve(controls, targets, w0=w, prior=w[::-1] + 0.3, strength=0.0)
    assert np.array_equal(zero.weights, plain.weights)
    assert np.array_equal(zero.iterations, plain.iterations)
    assert np.array_equal(zero.points, plain.points)
    assert np.array_equal(zero.energy, plain.energy)


def test_large_strength_returns_the_prior(rotated_grid):
    V, F, X, origin, mk = rotated_grid
    w = smooth_weights(5, 4, seed=13)
    controls = np.array([3, 17, 30, 44, 58])
    targets = _noisy_targets(mk, w, controls, 14)
    prior = w + np.array([0.1, -0.05, 0.0, 0.2])
    res = mk.solve(controls, targets, w0=w, prior=prior, strength=1e8, tol=1e-10)
    assert res.converged.all()
    assert_allclose(res.weights, prior, atol=1e-6)
    # the controls still sit on their targets (hard constraints)
    assert res.control_error.max() <= 1e-9
    # and a moderate strength lands between the plain solution and the prior
    plain = mk.solve(controls, targets, w0=w, tol=1e-10)
    mid = mk.solve(controls, targets, w0=w, prior=prior, strength=1.0, tol=1e-10)
    d_plain, d_mid = np.abs(plain.weights - prior).max(axis=1), np.abs(mid.weights - prior).max(axis=1)
    assert np.all(d_mid < d_plain)


def test_ridge_makes_a_flat_valley_unique():
    # two identical examples: the energy depends on their sum only, so the plain solve keeps
    # whatever split its start had; the ridge picks the split of the prior
    V, F = grid()
    origin = int(np.argmin(np.linalg.norm(V, axis=1)))
    R = V @ rotation([1, 0, 0], 0.7).T
    mk = MeshIK(V, F, np.stack([V, R, R, V @ rotation([0, 1, 0], 0.7).T]), anchors=[origin])
    w = np.array([[0.4, 0.2, 0.2, 0.2]])
    controls = np.array([3, 17, 30, 44, 58])
    targets = _noisy_targets(mk, w, controls, 15)
    starts = [np.array([[0.4, 0.4, 0.0, 0.2]]), np.array([[0.4, 0.0, 0.4, 0.2]])]
    plain = [mk.solve(controls, targets, w0=s, tol=1e-10, max_iter=60) for s in starts]
    assert abs(plain[0].weights[0, 1] - plain[1].weights[0, 1]) > 0.1  # not unique
    prior = np.array([[0.35, 0.3, 0.1, 0.25]])
    ridge = [mk.solve(controls, targets, w0=s, prior=prior, strength=1e-3, tol=1e-10, max_iter=60)
             for s in starts]
    assert ridge[0].converged.all() and ridge[1].converged.all()
    assert_allclose(ridge[0].weights, ridge[1].weights, atol=1e-6)
    assert_allclose(ridge[0].points, ridge[1].points, atol=1e-6)
    # along the valley the data term is flat: the split between the twins is the prior's
    diff = ridge[0].weights[0, 1] - ridge[0].weights[0, 2]
    assert_allclose(diff, prior[0, 1] - prior[0, 2], atol=1e-6)


def test_ridge_scale_is_the_mean_curvature_of_the_shape_directions(rotated_grid):
    V, F, X, origin, mk = rotated_grid
    controls = np.array([3, 17, 30, 44, 58])
    setup = mk._control_setup(controls)
    _, _, fixed, system, D, schur_init, DLD = setup
    H = mk._hessian(system, np.full((1, 4), 0.25), D, schur_init, DLD, fixed)[0]
    # the mean of the model's curvatures along an orthonormal basis of the zero-sum directions
    basis = np.linalg.qr(np.eye(4) - 0.25)[0][:, :3]
    assert_allclose(np.sum(basis * (H @ basis), axis=0).mean(), mk.ridge_scale(controls), rtol=1e-10)
    assert 0 < mk.ridge_scale(controls) < np.trace(H) / 4


@pytest.mark.parametrize("strength", [-1e-3, np.nan, np.inf])
def test_error_strength_negative_or_not_finite(rotated_grid, strength):
    V, F, X, origin, mk = rotated_grid
    controls = np.array([3, 17, 30])
    with pytest.raises(InputError, match="strength must be a finite number >= 0"):
        mk.solve(controls, mk.blend(np.full((1, 4), 0.25))[:, controls], strength=strength)


def test_error_prior_frame_count(rotated_grid):
    V, F, X, origin, mk = rotated_grid
    controls = np.array([3, 17, 30])
    w = np.full((2, 4), 0.25)
    with pytest.raises(InputError, match="prior has 1 frames, targets have 2"):
        mk.solve(controls, mk.blend(w)[:, controls], prior=w[:1], strength=0.1)
