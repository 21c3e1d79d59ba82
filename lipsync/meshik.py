"""MeshIK (Sumner, Zwicker, Gotsman & Popović 2005): nonlinear blends of example meshes.

:class:`MeshIK` holds a rest mesh and K example meshes of the same topology and offers

- :meth:`MeshIK.blend` -- weights (T, K) to meshes (T, n, 3): per triangle the nonlinear blend
  ``M(w) = exp(sum_k w_k log R_k) sum_k w_k S_k`` of the examples' polar-decomposed deformation
  gradients, then one Poisson solve ``x = argmin sum_t a_t ||D_t(x) - M_t(w) B_t||^2`` with the
  anchor vertices fixed (``a_t`` rest areas, ``D_t`` see :mod:`lipsync.deformation`);
- :meth:`MeshIK.solve` -- MeshIK proper: control vertex targets (T, c, 3) to weights and meshes,
  minimising the same energy over ``w`` and ``x`` with the control vertices held exactly at
  their targets (hard constraints, by elimination), by Gauss-Newton on ``w`` with the K x K
  Schur complement of the prefactored ``G^T A G``;
- :meth:`MeshIK.linear_blend` -- the linear blendshape baseline ``rest + sum_k w_k (X_k - rest)``.

Anchors. Anchor vertices follow the linear blend, ``x_a(w) = rest_a + sum_k w_k (X_k,a - rest_a)``
(for anchors the examples do not move, which is the usual case, that is the rest position).
Every connected component needs one fixed vertex to pin its translation: with
``auto_anchor=True`` (default) each component without an anchor gets its lowest-index vertex as
an anchor (listed in ``auto_anchors_``); with ``auto_anchor=False`` such a component is an error.

Static triangles. Triangles that no example deforms (all ``T_k = I`` within ``static_tol``) have
``M(w) = (sum_k w_k) I``; their contribution is precomputed, so per-frame work runs only over the
deformed ("active") triangles.

Speed. The cost is Poisson solves (cholespy, ~1 ms per right-hand-side column on the ICT head,
flat in the number of columns) and per-triangle kernels. A Gauss-Newton iteration needs one
solve of 3 columns (the energy at the new weights, whose ``x`` also gives the next gradient);
a Schur complement needs 3K more. :meth:`MeshIK.solve` with ``sequence=True`` (default) treats
the frames as a clip: each frame starts from the better of ``w0`` and the previous frame's
solution and reuses the previous frame's model, which BFGS updates keep close to the true
Hessian, so few Schur complements are computed. Per-frame vertex arrays are vertex-major
``(n, 3, T)``, the solver's right-hand-side layout.
"""

import warnings

import numpy as np
import scipy.sparse as sp
from numba import njit
from scipy.sparse.csgraph import connected_components

from lipsync import deformation as dg
from lipsync.errors import ConvergenceError, InputError

# numba probes TBB first and warns that this machine's TBB is too old, then uses OpenMP
warnings.filterwarnings("ignore", message="The TBB threading layer requires")


class _Factor:
    """Sparse Cholesky of an SPD matrix, solving many right-hand sides (cholespy, scipy fallback)."""

    def __init__(self, A):
        A = sp.csr_matrix(A)
        self.n = A.shape[0]
        try:
            import cholespy

            coo = A.tocoo()
            self._chol = cholespy.CholeskySolverD(
                self.n, coo.row.astype(np.int32), coo.col.astype(np.int32),
                coo.data.astype(np.float64), cholespy.MatrixType.COO)
            self.backend = "cholespy"
        except ImportError:  # pragma: no cover - cholespy is a pinned dependency
            import scipy.sparse.linalg as sla

            self._lu = sla.splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A")
            self.backend = "scipy"

    def solve(self, b):
        """Solve for ``b`` of shape (n,) or (n, r)."""
        b = np.ascontiguousarray(b, dtype=np.float64)
        if self.backend == "cholespy":
            x = np.empty_like(b)
            self._chol.solve(b, x)
            return x
        return self._lu.solve(b)


@njit(cache=True, inline="always")
def _fill(M, p, q, r0, r1, r2, t2):
    # M = I + p [r]_x + q (r r^T - t2 I)
    M[0, 0] = 1.0 + q * (r0 * r0 - t2)
    M[1, 1] = 1.0 + q * (r1 * r1 - t2)
    M[2, 2] = 1.0 + q * (r2 * r2 - t2)
    M[0, 1] = -p * r2 + q * r0 * r1
    M[1, 0] = p * r2 + q * r0 * r1
    M[0, 2] = p * r1 + q * r0 * r2
    M[2, 0] = -p * r1 + q * r0 * r2
    M[1, 2] = -p * r0 + q * r1 * r2
    M[2, 1] = p * r0 + q * r1 * r2


@njit(cache=True, inline="always")
def _exp_and_jacobian(r0, r1, r2, R, J, want_j):
    """R = exp([r]_x) and (if want_j) the left Jacobian J(r), Rodrigues form."""
    t2 = r0 * r0 + r1 * r1 + r2 * r2
    t = np.sqrt(t2)
    if t < 1e-4:  # dg.SMALL_ANGLE
        a = 1.0 - t2 / 6.0
        b = 0.5 - t2 / 24.0
        c = 1.0 / 6.0 - t2 / 120.0
    else:
        st = np.sin(t)
        a = st / t
        b = (1.0 - np.cos(t)) / t2
        c = (t - st) / (t2 * t)
    _fill(R, a, b, r0, r1, r2, t2)
    if want_j:
        _fill(J, b, c, r0, r1, r2, t2)


# The kernels are serial (nogil): on the shared 2-core machine numba's thread pool made them
# 2-4x slower under load, and the per-frame work is small.
@njit(cache=True, nogil=True)
def _blend_kernel(Y, tri, coef, area, g0, s):
    """Per frame: G^T A (M B) into a vertex-major (n, 3, T) array; and sum a |M B|^2 (T,).

    Y (T, ma, 9): blended rotation vector (3) and blended S B (3x2 row-major) of the active
    triangles; the static triangles add ``s_f g0`` (g0 (n, 3), s (T,) the weight sums).
    """
    T, ma = Y.shape[0], Y.shape[1]
    n = g0.shape[0]
    rhs = np.empty((n, 3, T))
    for v in range(n):
        for c in range(3):
            for f in range(T):
                rhs[v, c, f] = g0[v, c] * s[f]
    fwf = np.zeros(T)
    R = np.empty((3, 3))
    J = np.empty((3, 3))
    # triangles outside, frames inside: a vertex's (3, T) block is touched once per triangle
    for t in range(ma):
        for f in range(T):
            y = Y[f, t]
            _exp_and_jacobian(y[0], y[1], y[2], R, J, False)
            for c in range(3):
                m0 = R[c, 0] * y[3] + R[c, 1] * y[5] + R[c, 2] * y[7]
                m1 = R[c, 0] * y[4] + R[c, 1] * y[6] + R[c, 2] * y[8]
                fwf[f] += area[t] * (m0 * m0 + m1 * m1)
                for l in range(3):
                    rhs[tri[t, l], c, f] += coef[t, 0, l] * m0 + coef[t, 1, l] * m1
    return rhs, fwf


@njit(cache=True, nogil=True)
def _jacobian_kernel(Y, logs, P, tri, coef, area, n):
    """Per frame: sqrt(a) dF/dw (ma*6, K), G^T A dF/dw (n, 3, K) and <dF/dw_k, A F> (K).

    logs (ma, 3, K) example rotation vectors, P (ma, 3, 2, K) example S_k B.
    """
    T, ma = Y.shape[0], Y.shape[1]
    K = logs.shape[2]
    Jw = np.empty((T, ma * 6, K))
    gtwj = np.zeros((T, n, 3, K))
    jtwf = np.zeros((T, K))
    for f in range(T):
        R = np.empty((3, 3))
        Jl = np.empty((3, 3))
        Q = np.empty((3, 2))
        om = np.empty((3, K))
        jk = np.empty((3, 2, K))
        for t in range(ma):
            y = Y[f, t]
            _exp_and_jacobian(y[0], y[1], y[2], R, Jl, True)
            for c in range(3):
                Q[c, 0] = R[c, 0] * y[3] + R[c, 1] * y[5] + R[c, 2] * y[7]
                Q[c, 1] = R[c, 0] * y[4] + R[c, 1] * y[6] + R[c, 2] * y[8]
            for i in range(3):
                for k in range(K):
                    om[i, k] = Jl[i, 0] * logs[t, 0, k] + Jl[i, 1] * logs[t, 1, k] + Jl[i, 2] * logs[t, 2, k]
            for j in range(2):
                for k in range(K):
                    # d(R S B)/dw_k = [omega_k]_x Q + R (S_k B)
                    jk[0, j, k] = om[1, k] * Q[2, j] - om[2, k] * Q[1, j]
                    jk[1, j, k] = om[2, k] * Q[0, j] - om[0, k] * Q[2, j]
                    jk[2, j, k] = om[0, k] * Q[1, j] - om[1, k] * Q[0, j]
                for c in range(3):
                    for k in range(K):
                        jk[c, j, k] += R[c, 0] * P[t, 0, j, k] + R[c, 1] * P[t, 1, j, k] + R[c, 2] * P[t, 2, j, k]
            sa = np.sqrt(area[t])
            for c in range(3):
                for j in range(2):
                    q = area[t] * Q[c, j]
                    row = t * 6 + c * 2 + j
                    for k in range(K):
                        Jw[f, row, k] = sa * jk[c, j, k]
                        jtwf[f, k] += q * jk[c, j, k]
                for l in range(3):
                    v = tri[t, l]
                    c0, c1 = coef[t, 0, l], coef[t, 1, l]
                    for k in range(K):
                        gtwj[f, v, c, k] += c0 * jk[c, 0, k] + c1 * jk[c, 1, k]
    return Jw, gtwj, jtwf


@njit(cache=True, nogil=True)
def _gradient_kernel(Y, x, logs, P, tri, g, area):
    """Per frame: <dF/dw_k, A (D(x) - F)> summed over the active triangles, shape (T, K).

    x (n, 3, T) vertex-major positions.
    """
    T, ma = Y.shape[0], Y.shape[1]
    K = logs.shape[2]
    out = np.zeros((T, K))
    R = np.empty((3, 3))
    Jl = np.empty((3, 3))
    Q = np.empty((3, 2))
    e = np.empty((3, 2))
    Et = np.empty((3, 2))
    for t in range(ma):  # triangles outside, frames inside (see _blend_kernel)
        for f in range(T):
            y = Y[f, t]
            _exp_and_jacobian(y[0], y[1], y[2], R, Jl, True)
            a = area[t]
            for c in range(3):
                Q[c, 0] = R[c, 0] * y[3] + R[c, 1] * y[5] + R[c, 2] * y[7]
                Q[c, 1] = R[c, 0] * y[4] + R[c, 1] * y[6] + R[c, 2] * y[8]
                for j in range(2):
                    d = 0.0
                    for l in range(3):
                        d += g[t, j, l] * x[tri[t, l], c, f]
                    e[c, j] = a * (d - Q[c, j])
            # <[omega_k]_x Q, e> = omega_k . sum_j q_j x e_j and omega_k = Jl log_k
            z0 = Q[1, 0] * e[2, 0] - Q[2, 0] * e[1, 0] + Q[1, 1] * e[2, 1] - Q[2, 1] * e[1, 1]
            z1 = Q[2, 0] * e[0, 0] - Q[0, 0] * e[2, 0] + Q[2, 1] * e[0, 1] - Q[0, 1] * e[2, 1]
            z2 = Q[0, 0] * e[1, 0] - Q[1, 0] * e[0, 0] + Q[0, 1] * e[1, 1] - Q[1, 1] * e[0, 1]
            u0 = Jl[0, 0] * z0 + Jl[1, 0] * z1 + Jl[2, 0] * z2
            u1 = Jl[0, 1] * z0 + Jl[1, 1] * z1 + Jl[2, 1] * z2
            u2 = Jl[0, 2] * z0 + Jl[1, 2] * z1 + Jl[2, 2] * z2
            # <R P_k, e> = <P_k, R^T e>
            for c in range(3):
                for j in range(2):
                    Et[c, j] = R[0, c] * e[0, j] + R[1, c] * e[1, j] + R[2, c] * e[2, j]
            for k in range(K):
                v = u0 * logs[t, 0, k] + u1 * logs[t, 1, k] + u2 * logs[t, 2, k]
                for c in range(3):
                    v += P[t, c, 0, k] * Et[c, 0] + P[t, c, 1, k] * Et[c, 1]
                out[f, k] += v
    return out


def _bfgs(H, s, y):
    """BFGS update of models H (t, K, K) with steps s (t, K) and gradient changes y (t, K)."""
    Hs = np.einsum("tkl,tl->tk", H, s)
    sHs = np.einsum("tk,tk->t", s, Hs)
    sy = np.einsum("tk,tk->t", s, y)
    ok = (sy > 1e-12 * np.linalg.norm(s, axis=1) * np.linalg.norm(y, axis=1)) & (sHs > 0)
    safe = lambda v: np.where(ok, v, 1.0)[:, None, None]  # noqa: E731
    upd = y[:, :, None] * y[:, None, :] / safe(sy) - Hs[:, :, None] * Hs[:, None, :] / safe(sHs)
    return H + np.where(ok[:, None, None], upd, 0.0)


class MeshIKResult:
    """Output of :meth:`MeshIK.solve`.

    Attributes
    ----------
    weights : (T, K) float
    points : (T, n, 3) float or None
        Solved meshes (None if ``return_points=False``).
    iterations : (T,) int
        Gauss-Newton iterations per frame.
    converged : (T,) bool
    energy : (T,) float
        Final area-weighted gradient residual ``sum_t a_t ||D_t(x) - M_t B_t||^2``.
    control_error : (T,) float
        Largest distance of a control vertex from its target (units of the mesh); the
        constraints are hard, so this is round-off (0 when the targets are copied exactly).
    """

    def __init__(self, weights, points, iterations, converged, energy, control_error):
        self.weights = weights
        self.points = points
        self.iterations = iterations
        self.converged = converged
        self.energy = energy
        self.control_error = control_error


class _System:
    """The Poisson system with a fixed vertex set, factored once."""

    def __init__(self, L, fixed, n):
        self.fixed = np.asarray(fixed)
        self.free = np.setdiff1d(np.arange(n), self.fixed)
        Lr = L[self.free]
        self.L_fC = Lr[:, self.fixed].tocsr()
        self.factor = _Factor(Lr[:, self.free])


def _check_finite(a, what, path=None):
    if not np.all(np.isfinite(a)):
        raise InputError(f"{what} contains NaN or infinite values", path)


class MeshIK:
    """Nonlinear blends of example meshes and MeshIK.

    Parameters
    ----------
    rest_V : (n, 3) float
        Rest mesh vertices.
    F : (m, 3) int
        Triangles (triangulate quads first, e.g. with :func:`lipsync.meshes.read_mesh`).
    examples : (K, n, 3) float
        Example meshes, same topology as the rest; include the rest itself if it is a shape.
    anchors : (a,) int
        Vertex ids held fixed (at the linear blend of the examples).
    area_weighted : bool
        Weight each triangle's energy by its rest area (the proper discretisation; without it
        sliver triangles dominate).
    auto_anchor : bool
        Anchor one vertex of every connected component that has no anchor (else an error).
    static_tol : float
        Triangles whose example gradients are all within this of identity are static.
    name : str, optional
        Name used in error messages (e.g. the character file).
    """

    def __init__(self, rest_V, F, examples, anchors, area_weighted=True, auto_anchor=True,
                 static_tol=1e-9, name=None):
        V = np.asarray(rest_V, dtype=np.float64)
        F = np.asarray(F)
        X = np.asarray(examples, dtype=np.float64)
        if V.ndim != 2 or V.shape[1] != 3:
            raise InputError(f"rest vertices must have shape (n, 3), got {V.shape}", name)
        if F.ndim != 2 or F.shape[1] != 3 or not np.issubdtype(F.dtype, np.integer):
            raise InputError(f"faces must be an (m, 3) integer array, got {F.shape} {F.dtype}", name)
        n = len(V)
        if F.size and (F.min() < 0 or F.max() >= n):
            raise InputError(f"face vertex ids must be in 0..{n - 1}", name)
        if X.ndim != 3 or X.shape[2] != 3:
            raise InputError(f"examples must have shape (K, n, 3), got {X.shape}", name)
        if X.shape[1] != n:
            raise InputError(f"examples have {X.shape[1]} vertices, the rest mesh has {n}", name)
        _check_finite(V, "rest mesh", name)
        for k in range(len(X)):
            _check_finite(X[k], f"example {k}", name)
        F = F.astype(np.int64)
        B, N, Einv, area = dg.triangle_frames(V, F)
        edge2 = max(float(np.max(np.ptp(V, axis=0))) ** 2, 1e-300)
        bad = np.nonzero(~(area > 1e-14 * edge2))[0]
        if len(bad):
            raise InputError(f"rest mesh has {len(bad)} degenerate (zero-area) triangles, "
                             f"e.g. {bad[:5].tolist()}", name)
        anchors = np.unique(np.asarray(anchors if anchors is not None else [], dtype=np.int64))
        if len(anchors) == 0:
            raise InputError("no anchor vertex: give at least one anchor to pin the translation", name)
        if anchors.min() < 0 or anchors.max() >= n:
            raise InputError(f"anchor vertex ids must be in 0..{n - 1}", name)

        self.rest_V, self.F, self.examples = V, F, X
        self.n_vertices, self.n_examples, self.name = n, len(X), name
        self.area_weighted = area_weighted
        g = dg.gradient_coefficients(Einv)
        self.G = dg.gradient_operator(F, g, n)
        self.B = B
        w = area if area_weighted else np.ones(len(F))
        self.tri_weight = w
        self.L = (self.G.T @ sp.diags(np.repeat(w, 2)) @ self.G).tocsr()

        ncomp, label = connected_components(self.L, directed=False)
        lonely = np.setdiff1d(np.arange(ncomp), label[anchors])
        firsts = np.array([np.argmax(label == c) for c in lonely], dtype=np.int64)
        if len(lonely) and not auto_anchor:
            raise InputError(f"{len(lonely)} connected components have no anchor (e.g. the one with "
                             f"vertex {firsts[0]}); add anchors or use auto_anchor=True", name)
        self.auto_anchors_ = firsts
        self.anchors_ = np.union1d(anchors, firsts)
        self._user_anchors = anchors
        self._label = label
        self.n_components_ = ncomp

        T = dg.example_gradients(X, F, B, N, Einv)
        dev = np.abs(T - np.eye(3)).max(axis=(0, 2, 3))
        active = np.nonzero(dev > static_tol)[0]
        static = np.setdiff1d(np.arange(len(F)), active)
        self.active_ = active
        R, S = dg.polar(T[:, active])
        logs = dg.consistent_logs(dg.rotation_log(R))
        Ba = B[active]
        P = S @ Ba  # (K, ma, 3, 2)
        self.logs_, self.stretch_ = logs, S
        # per-frame weighted sums are one GEMM: weights (T,K) @ E (K, ma*9)
        self._E = np.concatenate([logs, P.reshape(len(X), len(active), 6)], axis=2).reshape(len(X), -1)
        self._logs_k = np.ascontiguousarray(logs.transpose(1, 2, 0))
        self._P_k = np.ascontiguousarray(P.transpose(1, 2, 3, 0))
        self._tri = np.ascontiguousarray(F[active])
        self._coef = np.ascontiguousarray(g[active] * w[active, None, None])
        self._g = np.ascontiguousarray(g[active])
        self._area = np.ascontiguousarray(w[active])
        # static triangles: F_t = s B_t with s = sum(w)
        Bs = np.zeros((len(F), 3, 2))
        Bs[static] = B[static]
        self._g0 = np.ascontiguousarray(self.G.T @ (np.repeat(w, 2)[:, None] * Bs.transpose(0, 2, 1).reshape(-1, 3)))
        self._c_static = 2.0 * float(w[static].sum())
        self._systems = {}
        self._blend_system = self._system(self.anchors_)

    # -- helpers -------------------------------------------------------------------------
    def _system(self, fixed):
        key = tuple(fixed.tolist())
        if key not in self._systems:
            if len(self._systems) > 4:
                self._systems.pop(next(iter(self._systems)))
            self._systems[key] = _System(self.L, fixed, self.n_vertices)
        return self._systems[key]

    def _check_weights(self, weights):
        W = np.atleast_2d(np.asarray(weights, dtype=np.float64))
        if W.ndim != 2 or W.shape[1] != self.n_examples:
            raise InputError(f"weights must have shape (T, {self.n_examples}), got {W.shape}", self.name)
        _check_finite(W, "weights", self.name)
        return W

    def _anchor_delta(self, a=None):
        a = self.anchors_ if a is None else a
        return self.examples[:, a] - self.rest_V[a]  # (K, a, 3)

    # Per-frame vertex arrays are vertex-major (n, 3, T): the layout the solver takes as
    # right-hand sides (n, 3T), so no transposes between the kernels and the solves.
    def _rhs(self, W):
        """G^T A M(w) B over all vertices (n, 3, T) and sum_t a_t |M_t B_t|^2 (T,); and Y."""
        Y = (W @ self._E).reshape(len(W), len(self.active_), 9)
        s = W.sum(axis=1)
        rhs, fwf = _blend_kernel(Y, self._tri, self._coef, self._area, self._g0, s)
        return rhs, fwf + s * s * self._c_static, Y

    def _poisson(self, system, rhs, fixed_pos):
        """Solve the system for frames: rhs (n, 3, T), fixed_pos (|C|, 3, T) -> x (n, 3, T)."""
        T = rhs.shape[2]
        nf, nc = len(system.free), len(system.fixed)
        b = rhs[system.free].reshape(nf, 3 * T) - system.L_fC @ fixed_pos.reshape(nc, 3 * T)
        x = np.empty((self.n_vertices, 3, T))
        x[system.free] = system.factor.solve(b).reshape(nf, 3, T)
        x[system.fixed] = fixed_pos
        return x

    def _energy(self, x, rhs, fwf):
        n = self.n_vertices
        Lx = (self.L @ x.reshape(n, -1)).reshape(n, 3, -1)
        return np.einsum("vct,vct->t", x, Lx - 2 * rhs) + fwf, Lx

    def _fixed_positions(self, W, D, base=None):
        """Fixed vertices (|C|, 3, T): ``base`` (T, |C|, 3) (default rest anchors) + sum_k w_k D_k."""
        lin = np.einsum("kac,tk->act", D, W)
        return lin + (self.rest_V[self.anchors_][:, :, None] if base is None else base.transpose(1, 2, 0))

    # -- public API ----------------------------------------------------------------------
    def blend(self, weights, chunk=32, threads=2):
        """Nonlinear blend with given weights: one Poisson solve per frame.

        Parameters
        ----------
        weights : (T, K) or (K,) float
        chunk : int
            Frames solved together (memory ~ chunk * n * 50 bytes).
        threads : int
            2: build the next chunk's right-hand sides (numba, without the GIL) in a worker
            thread while this chunk is solved (the solver holds the GIL); 1: all in this thread.
            The results are identical.

        Returns
        -------
        (T, n, 3) float
        """
        W = self._check_weights(weights)
        out = np.empty((len(W), self.n_vertices, 3))
        sysb = self._blend_system
        D = self._anchor_delta()
        starts = range(0, len(W), chunk)
        if threads > 1 and len(starts) > 1:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(1) as pool:
                pending = pool.submit(self._rhs, W[:chunk])
                for i in starts:
                    rhs = pending.result()[0]
                    if i + chunk < len(W):
                        pending = pool.submit(self._rhs, W[i + chunk:i + 2 * chunk])
                    Wc = W[i:i + chunk]
                    out[i:i + chunk] = self._poisson(sysb, rhs, self._fixed_positions(Wc, D)).transpose(2, 0, 1)
            return out
        for i in starts:
            Wc = W[i:i + chunk]
            rhs, _, _ = self._rhs(Wc)
            out[i:i + chunk] = self._poisson(sysb, rhs, self._fixed_positions(Wc, D)).transpose(2, 0, 1)
        return out

    def linear_blend(self, weights):
        """Linear blendshapes ``rest + sum_k w_k (X_k - rest)``: (T, K) -> (T, n, 3)."""
        W = self._check_weights(weights)
        delta = (self.examples - self.rest_V).reshape(self.n_examples, -1)
        return (self.rest_V.reshape(-1) + W @ delta).reshape(len(W), self.n_vertices, 3)

    def linear_weights(self, control_ids, targets):
        """Least-squares ``w`` with ``sum_k w_k X_k[control] ~ targets``: (T, c, 3) -> (T, K)."""
        A = self.examples[:, control_ids].reshape(self.n_examples, -1).T
        Y = targets.reshape(len(targets), -1).T
        return np.linalg.lstsq(A, Y, rcond=None)[0].T

    def solve(self, control_ids, targets, w0=None, tol=1e-4, max_iter=30, refresh=None, chunk=8,
              return_points=True, raise_on_failure=False, sequence=True, secant=True):
        """MeshIK: weights and meshes whose control vertices sit exactly on the targets.

        Minimises ``sum_t a_t ||D_t(x) - M_t(w) B_t||^2`` over ``x`` and ``w`` with
        ``x[control_ids] = targets`` (hard) and the anchors fixed; Gauss-Newton on ``w``,
        each step eliminating ``x`` through the factored system (a K x K Schur complement),
        with step halving when the energy would rise. A frame stops when its step satisfies
        ``max|dw| <= tol * max(1, max|w|)``.

        Parameters
        ----------
        control_ids : (c,) int
            Control vertices. A control that is also an anchor is a control here, and the
            auto-anchor of a component holding a control is released.
        targets : (T, c, 3) float
            Their positions per frame.
        w0 : (T, K) float, optional
            Warm start (e.g. NNLS weights); default: :meth:`linear_weights`.
        tol : float
            Relative step tolerance.
        max_iter : int
            Gauss-Newton iterations per frame at most.
        refresh : int, optional
            Recompute the K x K Schur complement every ``refresh`` iterations and after any
            shortened step (1: plain Gauss-Newton; larger: cheaper iterations that reuse it
            with the exact gradient; 0: only at the start and after shortened steps).
            Default: 10 with ``sequence=True`` (the BFGS-updated model rarely needs it), else 5.
        chunk : int
            Frames processed together (memory ~ chunk * (n + 6 m) * K * 16 bytes).
        return_points : bool
            Also return the meshes.
        raise_on_failure : bool
            Raise :class:`~lipsync.errors.ConvergenceError` if a frame hits ``max_iter``.
        sequence : bool
            The frames are a sequence (consecutive frames of a clip). The frames are split
            into ``chunk`` contiguous segments solved side by side; within a segment each
            frame starts from ``w0`` or from the previous frame's solution, whichever has
            the lower energy, and takes the previous frame's Schur complement as its first
            Gauss-Newton model (refreshed after ``refresh`` iterations or a shortened step).
            The gradient is exact, so this changes the path, not the minimum; it needs
            far fewer Poisson solves. False: every frame on its own from ``w0`` with a fresh
            Schur complement (the reference path).

        Returns
        -------
        MeshIKResult
        """
        n, K = self.n_vertices, self.n_examples
        if refresh is None:
            refresh = 10 if sequence else 5
        ids = np.asarray(control_ids)
        if ids.ndim != 1 or len(ids) == 0 or not np.issubdtype(ids.dtype, np.integer):
            raise InputError("control_ids must be a non-empty 1-D integer array", self.name)
        if ids.min() < 0 or ids.max() >= n:
            raise InputError(f"control vertex ids must be in 0..{n - 1}, got {ids.min()}..{ids.max()}",
                             self.name)
        if len(np.unique(ids)) != len(ids):
            raise InputError("control_ids contains duplicates", self.name)
        # controls take precedence over anchors; an auto-anchor is dropped where its
        # component holds a control vertex (the control pins it)
        anchors = np.setdiff1d(self._user_anchors, ids)
        auto = self.auto_anchors_[~np.isin(self._label[self.auto_anchors_], self._label[ids])]
        anchors = np.union1d(anchors, auto)
        Yt = np.asarray(targets, dtype=np.float64)
        if Yt.ndim == 2:
            Yt = Yt[None]
        if Yt.shape[1:] != (len(ids), 3):
            raise InputError(f"targets must have shape (T, {len(ids)}, 3), got {Yt.shape}", self.name)
        _check_finite(Yt, "targets", self.name)
        T = len(Yt)
        W = self.linear_weights(ids, Yt) if w0 is None else self._check_weights(w0).copy()
        if len(W) != T:
            raise InputError(f"w0 has {len(W)} frames, targets have {T}", self.name)

        fixed_ids = np.concatenate([anchors, ids])
        system = self._system(fixed_ids)
        D = np.zeros((K, len(fixed_ids), 3))
        D[:, :len(anchors)] = self._anchor_delta(anchors)
        base = np.concatenate([self.rest_V[anchors][None].repeat(T, 0), Yt], axis=1)
        DCf = D.transpose(1, 2, 0).reshape(len(fixed_ids), 3 * K)
        LfCD = (system.L_fC @ DCf).reshape(len(system.free), 3, K)
        LCC = self.L[fixed_ids][:, fixed_ids]
        DLD = np.einsum("ack,acl->kl", DCf.reshape(-1, 3, K), (LCC @ DCf).reshape(-1, 3, K))

        iters = np.zeros(T, dtype=np.int64)
        conv = np.zeros(T, dtype=bool)
        energy = np.zeros(T)
        points = np.empty((T, n, 3)) if return_points else None
        err = np.zeros(T)
        if sequence:
            # step j solves frame j of every segment; each segment carries its last solution
            # and Schur complement to its next frame
            nseg = max(1, min(chunk, T))
            starts = np.linspace(0, T, nseg + 1).astype(np.int64)
            lengths = np.diff(starts)
            W_seg = np.zeros((nseg, K))
            H_seg = np.zeros((nseg, K, K))
            batches = []
            for j in range(int(lengths.max())):
                slots = np.nonzero(lengths > j)[0]
                batches.append((starts[slots] + j, slots, j > 0))
        else:
            batches = [(np.arange(i0, min(T, i0 + chunk)), None, False)
                       for i0 in range(0, T, chunk)]
        for sl, slots, carry in batches:
            out = self._gauss_newton(system, W[sl], base[sl], D, LfCD, DLD, fixed_ids, tol, max_iter,
                                     refresh, W_prev=W_seg[slots] if carry else None,
                                     H0=H_seg[slots] if carry else None, secant=secant)
            W[sl], x, iters[sl], conv[sl], energy[sl], H = out
            if slots is not None:
                W_seg[slots], H_seg[slots] = W[sl], H
            err[sl] = np.linalg.norm(x[ids].transpose(2, 0, 1) - Yt[sl], axis=2).max(axis=1)
            if return_points:
                points[sl] = x.transpose(2, 0, 1)
        if raise_on_failure and not conv.all():
            raise ConvergenceError(f"MeshIK did not converge in {max_iter} iterations for "
                                   f"{int((~conv).sum())} of {T} frames; raise max_iter or tol")
        return MeshIKResult(W, points, iters, conv, energy, err)

    def _state(self, system, W, base, D):
        rhs, fwf, Y = self._rhs(W)
        x = self._poisson(system, rhs, self._fixed_positions(W, D, base))
        E, Lx = self._energy(x, rhs, fwf)
        return rhs, Y, x, E, Lx

    def _hessian(self, system, W, Y, D, LfCD, DLD, fixed_ids):
        """Gauss-Newton K x K Schur complement psi^T A (I - P) psi for frames (t, K, K)."""
        K = self.n_examples
        free = system.free
        Jw, gtwj, _ = _jacobian_kernel(Y, self._logs_k, self._P_k, self._tri, self._coef,
                                       self._area, self.n_vertices)
        gtwj += self._g0[None, :, :, None]
        nt = len(W)
        jtwj = np.matmul(Jw.transpose(0, 2, 1), Jw) + self._c_static
        del Jw
        Dflat = D.transpose(1, 2, 0).reshape(-1, K)  # (|C|*3, K)
        gC = gtwj[:, fixed_ids].reshape(nt, -1, K)
        cross = np.matmul(Dflat.T[None], gC)
        psipsi = jtwj - cross - cross.transpose(0, 2, 1) + DLD
        gf = gtwj[:, free].reshape(nt, -1, K)
        del gtwj
        gf -= LfCD.reshape(1, -1, K)
        U = system.factor.solve(gf.transpose(1, 2, 0).reshape(len(free) * 3, -1)
                                .reshape(len(free), 3 * K * nt))
        U = U.reshape(len(free) * 3, K, nt).transpose(2, 0, 1)
        H = psipsi - np.matmul(gf.transpose(0, 2, 1), U)
        H = 0.5 * (H + H.transpose(0, 2, 1))
        return H + 1e-10 * np.trace(H, axis1=1, axis2=2)[:, None, None] * np.eye(K)

    def _gradient(self, W, Y, x, rhs, Lx, D, fixed_ids):
        """psi^T A e for frames (t, K): the negative half-gradient of the energy in w."""
        act = _gradient_kernel(Y, x, self._logs_k, self._P_k, self._tri, self._g, self._area)
        static = np.einsum("vct,vc->t", x, self._g0) - W.sum(axis=1) * self._c_static
        gtwe_C = Lx[fixed_ids] - rhs[fixed_ids]  # (|C|, 3, t)
        return act + static[:, None] - np.einsum("kac,act->tk", D, gtwe_C)

    def _gauss_newton(self, system, W, base, D, LfCD, DLD, fixed_ids, tol, max_iter, refresh,
                      W_prev=None, H0=None, secant=False):
        """Gauss-Newton for frames; W_prev: alternative starts, H0: initial models (T, K, K).

        ``secant``: BFGS-update the model with the exact gradients' differences between
        iterates, which adds the curvature Gauss-Newton leaves out (the blend's second
        derivatives against the residual) and makes a reused model improve.
        """
        T, K = W.shape
        iters = np.zeros(T, dtype=np.int64)
        conv = np.zeros(T, dtype=bool)
        if W_prev is None:
            rhs, Y, x, E, Lx = self._state(system, W, base, D)
        else:  # start from whichever of W and W_prev has the lower energy
            Wc = np.concatenate([W, W_prev])
            rhs, Y, x, E, Lx = self._state(system, Wc, np.concatenate([base, base]), D)
            pick = np.where(E[T:] < E[:T], np.arange(T, 2 * T), np.arange(T))
            W, rhs, Y, x, E, Lx = Wc[pick], rhs[:, :, pick], Y[pick], x[:, :, pick], E[pick], Lx[:, :, pick]
        H = np.zeros((T, K, K)) if H0 is None else np.array(H0, dtype=np.float64)
        stale = np.full(T, H0 is None)  # frames whose Schur complement must be recomputed
        s_last, g_last = np.zeros((T, K)), np.zeros((T, K))
        have_pair = np.zeros(T, dtype=bool)
        todo = np.arange(T)
        for it in range(max_iter):
            if len(todo) == 0:
                break
            if refresh and it > 0 and it % refresh == 0:
                stale[todo] = True
            redo = todo[stale[todo]]
            if len(redo):
                H[redo] = self._hessian(system, W[redo], Y[redo], D, LfCD, DLD, fixed_ids)
                stale[redo] = False
            grad = self._gradient(W[todo], Y[todo], x[:, :, todo], rhs[:, :, todo], Lx[:, :, todo], D,
                                  fixed_ids)
            if secant:
                upd = np.nonzero(have_pair[todo])[0]
                if len(upd):
                    H[todo[upd]] = _bfgs(H[todo[upd]], s_last[todo[upd]], g_last[todo[upd]] - grad[upd])
            step = np.linalg.solve(H[todo], grad[..., None])[..., 0]
            # step halving where the energy would rise
            nt = len(todo)
            alpha = np.ones(nt)
            Wn = W[todo] + step
            rn, Yn, xn, En, Lxn = self._state(system, Wn, base[todo], D)
            for _half in range(12):
                worse = np.nonzero(En > E[todo] * (1 + 1e-12))[0]
                if len(worse) == 0:
                    break
                if _half == 11:  # no descent along this step: keep the current state
                    alpha[worse] = 0.0
                    Wn[worse] = W[todo[worse]]
                    rn[:, :, worse], Yn[worse] = rhs[:, :, todo[worse]], Y[todo[worse]]
                    xn[:, :, worse] = x[:, :, todo[worse]]
                    En[worse] = E[todo[worse]]
                    Lxn[:, :, worse] = Lx[:, :, todo[worse]]
                    break
                alpha[worse] *= 0.5
                Wn[worse] = W[todo[worse]] + alpha[worse, None] * step[worse]
                r2, Y2, x2, E2, L2 = self._state(system, Wn[worse], base[todo[worse]], D)
                rn[:, :, worse], Yn[worse], xn[:, :, worse], En[worse] = r2, Y2, x2, E2
                Lxn[:, :, worse] = L2
            W[todo], E[todo], Y[todo] = Wn, En, Yn
            x[:, :, todo], rhs[:, :, todo] = xn, rn
            Lx[:, :, todo] = Lxn
            iters[todo] += 1
            s_last[todo], g_last[todo], have_pair[todo] = alpha[:, None] * step, grad, alpha > 0
            stale[todo[alpha < 1]] = True  # a shortened step: the reused model was poor
            small = np.abs(alpha[:, None] * step).max(axis=1) <= tol * np.maximum(1, np.abs(Wn).max(axis=1))
            conv[todo[small]] = True
            todo = todo[~small]
        return W, x, iters, conv, E, H
