"""numba kernels of :mod:`lipsync.meshik`: the per-triangle nonlinear blend and its derivatives.

Layouts. ``W (T, K)`` weights of T frames. ``Et (ma, K, 9)``: per active triangle and example
the rotation vector ``log R_k`` (3) and ``S_k B`` (3x2, row-major); ``E2 (ma*9, K)`` the same
data per component. The blends of all frames, ``Yt (ma, 9, T)`` (blended rotation vector ``r``
and stretch ``S(w) B`` per triangle and frame), are one BLAS product ``E2 @ W.T``, and so is the
contraction of :func:`residual`'s output with the examples (scalar loops over K inside the
kernels were slower on the ICT head). Per-frame vertex arrays are vertex-major ``(n, 3, T)``
(the solver's right-hand-side layout). The per-triangle, per-frame state ``St (ma, T, 12)``
holds ``r`` (3), the Rodrigues coefficients ``a, b, c`` (3) and ``Q = R(r) S(w) B`` (3x2,
row-major): what :func:`residual` needs, so the coefficients are computed once per evaluation.
Triangle-major layouts keep a triangle's frames together (frame-major per-triangle data,
read triangle by triangle, cost TLB misses: 1.7x slower measured).

Loops run triangles outside, frames inside: a vertex's ``(3, T)`` block is touched once per
triangle.

The kernels are serial and release the GIL: on the shared 2-core machine numba's thread
pool made them slower under load; :meth:`lipsync.meshik.MeshIK.blend` and
:meth:`~lipsync.meshik.MeshIK.solve` share frames out over threads instead.
"""

import numpy as np
from numba import njit

#: Below this squared angle (rad^2) the Rodrigues coefficients come from their Taylor series,
#: truncated where the next term is below 1e-19 (exact in double precision); above, from
#: sin/cos. Over 99 % of the blended rotations of a face are this small.
SERIES_T2 = 0.25


@njit(cache=True, inline="always")
def _series(t2):
    """The Rodrigues coefficients' Taylor series, exact in double precision for t2 < SERIES_T2."""
    a = 1.0 + t2 * (-1.0 / 6 + t2 * (1.0 / 120 + t2 * (-1.0 / 5040 + t2 * (
        1.0 / 362880 + t2 * (-1.0 / 39916800 + t2 * (1.0 / 6227020800 + t2 * (
            -1.0 / 1307674368000 + t2 * (1.0 / 355687428096000))))))))
    b = 0.5 + t2 * (-1.0 / 24 + t2 * (1.0 / 720 + t2 * (-1.0 / 40320 + t2 * (
        1.0 / 3628800 + t2 * (-1.0 / 479001600 + t2 * (1.0 / 87178291200 + t2 * (
            -1.0 / 20922789888000)))))))
    c = 1.0 / 6 + t2 * (-1.0 / 120 + t2 * (1.0 / 5040 + t2 * (-1.0 / 362880 + t2 * (
        1.0 / 39916800 + t2 * (-1.0 / 6227020800 + t2 * (1.0 / 1307674368000 + t2 * (
            -1.0 / 355687428096000)))))))
    return a, b, c


@njit(cache=True, inline="always")
def rodrigues(t2):
    """sin(t)/t, (1 - cos t)/t^2, (t - sin t)/t^3 for t^2 = ``t2``."""
    if t2 < SERIES_T2:
        return _series(t2)
    t = np.sqrt(t2)
    st = np.sin(t)
    return st / t, (1.0 - np.cos(t)) / t2, (t - st) / (t2 * t)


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
def _blend_one(W, f, e, y):
    K = e.shape[0]
    for i in range(9):
        y[i] = 0.0
    for k in range(K):
        wk = W[f, k]
        for i in range(9):
            y[i] += wk * e[k, i]


@njit(cache=True, nogil=True)
def blend_rhs(Yt, s, tri, coef, area, g0, St, want_state, rhs):
    """``G^T A M(w) B`` (n, 3, T) into ``rhs`` and ``sum_t a_t |M B|^2`` (T,), active triangles.

    ``Yt (ma, 9, T)``: the blends (:func:`blend`); ``coef (ma, 2, 3)``: the area-weighted
    gradient coefficients; the static triangles add ``s_f g0`` (g0 (n, 3), s (T,) the weight
    sums). Fills ``St`` if ``want_state``. A triangle's targets are computed for all frames
    first, so its scatter into ``rhs`` runs over contiguous frames.
    """
    ma, T = Yt.shape[0], Yt.shape[2]
    n = g0.shape[0]
    for v in range(n):
        for c in range(3):
            for f in range(T):
                rhs[v, c, f] = g0[v, c] * s[f]
    fwf = np.zeros(T)
    R = np.empty((3, 3))
    m = np.empty((3, 2, T))
    for t in range(ma):
        y = Yt[t]
        at = area[t]
        for f in range(T):
            r0, r1, r2 = y[0, f], y[1, f], y[2, f]
            t2 = r0 * r0 + r1 * r1 + r2 * r2
            a, b, c3 = rodrigues(t2)
            _fill(R, a, b, r0, r1, r2, t2)
            if want_state:
                St[t, f, 0], St[t, f, 1], St[t, f, 2] = r0, r1, r2
                St[t, f, 3], St[t, f, 4], St[t, f, 5] = a, b, c3
            for c in range(3):
                m0 = R[c, 0] * y[3, f] + R[c, 1] * y[5, f] + R[c, 2] * y[7, f]
                m1 = R[c, 0] * y[4, f] + R[c, 1] * y[6, f] + R[c, 2] * y[8, f]
                if want_state:
                    St[t, f, 6 + 2 * c] = m0
                    St[t, f, 7 + 2 * c] = m1
                fwf[f] += at * (m0 * m0 + m1 * m1)
                m[c, 0, f] = m0
                m[c, 1, f] = m1
        for l in range(3):
            v = tri[t, l]
            c0, c1 = coef[t, 0, l], coef[t, 1, l]
            for c in range(3):
                for f in range(T):
                    rhs[v, c, f] += c0 * m[c, 0, f] + c1 * m[c, 1, f]
    return rhs, fwf


@njit(cache=True, nogil=True)
def residual(St, x, tri, g, area, Z):
    """Energy ``sum a |D(x) - Q|^2`` (T,) and ``Z (ma, 9, T)`` over the active triangles.

    ``<dQ/dw_k, A (D(x) - Q)>`` is ``sum_t Et[t, k] . Z[t]`` (one matrix product, done by the
    caller). ``St`` from :func:`blend_rhs`, ``x (n, 3, T)``, ``g (ma, 2, 3)`` the unweighted
    coefficients; ``Z`` is filled.
    """
    ma, T = St.shape[0], St.shape[1]
    energy = np.zeros(T)
    R = np.empty((3, 3))
    Jl = np.empty((3, 3))
    e = np.empty((3, 2))
    for t in range(ma):
        at = area[t]
        z9 = Z[t]
        for f in range(T):
            st = St[t, f]
            r0, r1, r2 = st[0], st[1], st[2]
            t2 = r0 * r0 + r1 * r1 + r2 * r2
            _fill(R, st[3], st[4], r0, r1, r2, t2)
            _fill(Jl, st[4], st[5], r0, r1, r2, t2)
            for c in range(3):
                for j in range(2):
                    d = g[t, j, 0] * x[tri[t, 0], c, f] + g[t, j, 1] * x[tri[t, 1], c, f] \
                        + g[t, j, 2] * x[tri[t, 2], c, f] - st[6 + 2 * c + j]
                    energy[f] += at * d * d
                    e[c, j] = at * d
            q00, q01, q10, q11, q20, q21 = st[6], st[7], st[8], st[9], st[10], st[11]
            # <[omega_k]_x Q, e> = omega_k . sum_j q_j x e_j and omega_k = Jl log_k
            z0 = q10 * e[2, 0] - q20 * e[1, 0] + q11 * e[2, 1] - q21 * e[1, 1]
            z1 = q20 * e[0, 0] - q00 * e[2, 0] + q21 * e[0, 1] - q01 * e[2, 1]
            z2 = q00 * e[1, 0] - q10 * e[0, 0] + q01 * e[1, 1] - q11 * e[0, 1]
            z9[0, f] = Jl[0, 0] * z0 + Jl[1, 0] * z1 + Jl[2, 0] * z2
            z9[1, f] = Jl[0, 1] * z0 + Jl[1, 1] * z1 + Jl[2, 1] * z2
            z9[2, f] = Jl[0, 2] * z0 + Jl[1, 2] * z1 + Jl[2, 2] * z2
            # <R (S_k B), e> = <S_k B, R^T e>
            for c in range(3):
                for j in range(2):
                    z9[3 + 2 * c + j, f] = R[0, c] * e[0, j] + R[1, c] * e[1, j] + R[2, c] * e[2, j]
    return energy, Z


@njit(cache=True, nogil=True)
def static_residual(x, s, tri, g, area, B):
    """Static triangles (target ``s B``): energy (T,) and ``sum a <D(x) - s B, B>`` (T,)."""
    ms = tri.shape[0]
    T = x.shape[2]
    energy = np.zeros(T)
    grad = np.zeros(T)
    for t in range(ms):
        at = area[t]
        for f in range(T):
            for c in range(3):
                for j in range(2):
                    d = g[t, j, 0] * x[tri[t, 0], c, f] + g[t, j, 1] * x[tri[t, 1], c, f] \
                        + g[t, j, 2] * x[tri[t, 2], c, f] - s[f] * B[t, c, j]
                    energy[f] += at * d * d
                    grad[f] += at * d * B[t, c, j]
    return energy, grad


@njit(cache=True, nogil=True)
def jacobian(W, Et, tri, coef, area, n):
    """Per frame: sqrt(a) dQ/dw (T, ma*6, K), G^T A dQ/dw (n, 3, K, T) and <dQ/dw_k, A Q> (T, K)."""
    T, ma = W.shape[0], Et.shape[0]
    K = Et.shape[1]
    Jw = np.empty((T, ma * 6, K))
    gtwj = np.zeros((n, 3, K, T))
    jtwf = np.zeros((T, K))
    R = np.empty((3, 3))
    Jl = np.empty((3, 3))
    Q = np.empty((3, 2))
    om = np.empty((3, K))
    jk = np.empty((3, 2, K))
    y = np.empty(9)
    for t in range(ma):
        e = Et[t]
        sa = np.sqrt(area[t])
        for f in range(T):
            _blend_one(W, f, e, y)
            t2 = y[0] * y[0] + y[1] * y[1] + y[2] * y[2]
            a, b, c3 = rodrigues(t2)
            _fill(R, a, b, y[0], y[1], y[2], t2)
            _fill(Jl, b, c3, y[0], y[1], y[2], t2)
            for c in range(3):
                Q[c, 0] = R[c, 0] * y[3] + R[c, 1] * y[5] + R[c, 2] * y[7]
                Q[c, 1] = R[c, 0] * y[4] + R[c, 1] * y[6] + R[c, 2] * y[8]
            for i in range(3):
                for k in range(K):
                    om[i, k] = Jl[i, 0] * e[k, 0] + Jl[i, 1] * e[k, 1] + Jl[i, 2] * e[k, 2]
            for j in range(2):
                for k in range(K):
                    # d(R S B)/dw_k = [omega_k]_x Q + R (S_k B)
                    jk[0, j, k] = om[1, k] * Q[2, j] - om[2, k] * Q[1, j]
                    jk[1, j, k] = om[2, k] * Q[0, j] - om[0, k] * Q[2, j]
                    jk[2, j, k] = om[0, k] * Q[1, j] - om[1, k] * Q[0, j]
                for c in range(3):
                    for k in range(K):
                        jk[c, j, k] += R[c, 0] * e[k, 3 + j] + R[c, 1] * e[k, 5 + j] + R[c, 2] * e[k, 7 + j]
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
                        gtwj[v, c, k, f] += c0 * jk[c, 0, k] + c1 * jk[c, 1, k]
    return Jw, gtwj, jtwf

