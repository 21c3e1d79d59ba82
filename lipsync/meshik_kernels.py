"""numba kernels of :mod:`lipsync.meshik`: the per-triangle nonlinear blend and its derivatives.

Layouts. ``W (T, K)`` weights of T frames. ``E2 (ma*9, K)``: per active triangle, component
and example the rotation vector ``log R_k`` (3) and ``S_k B`` (3x2, row-major). The blends of
all frames, ``Yt (ma, 9, T)`` (blended rotation vector ``r`` and stretch ``S(w) B`` per
triangle and frame), are one BLAS product ``E2 @ W.T``, and so is the contraction of
:func:`residual`'s output with the examples (scalar loops over K inside the kernels were slower
on the ICT head; :func:`schur_terms`, which runs on few frames, loops over K instead).
Per-frame vertex arrays are vertex-major ``(n, 3, T)`` (the solver's right-hand-side layout).
The per-triangle, per-frame state ``St (ma, 12, T)`` holds ``r`` (3), the Rodrigues
coefficients ``a, b, c`` (3) and ``Q = R(r) S(w) B`` (3x2, row-major): what :func:`residual`
needs, so the coefficients are computed once per evaluation.
Triangle-major layouts keep a triangle's frames together (frame-major per-triangle data,
read triangle by triangle, cost TLB misses: 1.7x slower measured).

Loops run triangles outside, frames inside, and every per-triangle quantity is contiguous over
the frames, so the frame loops are branch-free straight-line code the compiler vectorises
(the rare rotations beyond the series' range are fixed up in a separate loop): 1.3-1.7x
faster than one frame at a time on the ICT head.

The kernels are serial and release the GIL: on the shared 2-core machine numba's thread
pool made them slower under load; :meth:`lipsync.meshik.MeshIK.blend` and
:meth:`~lipsync.meshik.MeshIK.solve` share frames out over threads instead.
"""

import numpy as np
from numba import njit

#: Triangles whose blends are formed (and whose gradient terms are summed) per matrix product:
#: 256 triangles x 9 x 16 frames is 0.3 MB, within the cache.
TRIANGLE_BLOCK = 256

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
def _matrix(p, q, r0, r1, r2, t2):
    """The entries (row-major) of ``I + p [r]_x + q (r r^T - t2 I)``, as scalars (so the frame
    loops around it stay vectorisable): ``R(r)`` with the Rodrigues coefficients ``(a, b)``,
    the left Jacobian ``J_l(r)`` with ``(b, c)``."""
    return (1.0 + q * (r0 * r0 - t2), -p * r2 + q * r0 * r1, p * r1 + q * r0 * r2,
            p * r2 + q * r0 * r1, 1.0 + q * (r1 * r1 - t2), -p * r0 + q * r1 * r2,
            -p * r1 + q * r0 * r2, p * r0 + q * r1 * r2, 1.0 + q * (r2 * r2 - t2))


@njit(cache=True, nogil=True)
def blend_rhs(E2, Wt, s, tri, coef, area, g0, St, want_state, rhs):
    """``G^T A M(w) B`` (n, 3, T) into ``rhs`` and ``sum_t a_t |M B|^2`` (T,), active triangles.

    ``E2 (ma*9, K)`` the examples, ``Wt (K, T)`` the weights (the blends ``E2 @ Wt`` are formed
    block by block, :data:`TRIANGLE_BLOCK` triangles at a time, so they stay in cache);
    ``coef (ma, 2, 3)``: the area-weighted gradient coefficients; the static triangles add
    ``s_f g0`` (g0 (n, 3), s (T,) the weight sums). Fills ``St`` if ``want_state``. A
    triangle's targets are computed for all frames first, so its scatter into ``rhs`` runs
    over contiguous frames.
    """
    ma, T = tri.shape[0], Wt.shape[1]
    n = g0.shape[0]
    for v in range(n):
        for c in range(3):
            for f in range(T):
                rhs[v, c, f] = g0[v, c] * s[f]
    fwf = np.zeros(T)
    scratch = np.empty((12, T))
    for t0 in range(0, ma, TRIANGLE_BLOCK):
        t1 = min(ma, t0 + TRIANGLE_BLOCK)
        Yb = np.dot(E2[9 * t0:9 * t1], Wt).reshape((t1 - t0, 9, T))
        for t in range(t0, t1):
            _blend_triangle(Yb[t - t0], t, tri, coef, area, St, want_state, rhs, fwf, scratch)
    return rhs, fwf


@njit(cache=True, inline="always")
def _blend_triangle(y, t, tri, coef, area, St, want_state, rhs, fwf, scratch):
    T = y.shape[1]
    at = area[t]
    st = St[t] if want_state else scratch
    cf = st[3:6]
    m = st[6:12]
    for f in range(T):
        t2 = y[0, f] * y[0, f] + y[1, f] * y[1, f] + y[2, f] * y[2, f]
        a, b, c3 = _series(t2)
        cf[0, f] = a
        cf[1, f] = b
        cf[2, f] = c3
    for f in range(T):
        t2 = y[0, f] * y[0, f] + y[1, f] * y[1, f] + y[2, f] * y[2, f]
        if t2 >= SERIES_T2:
            cf[0, f], cf[1, f], cf[2, f] = rodrigues(t2)
    for f in range(T):
        r0, r1, r2 = y[0, f], y[1, f], y[2, f]
        t2 = r0 * r0 + r1 * r1 + r2 * r2
        a, b = cf[0, f], cf[1, f]
        R00, R01, R02, R10, R11, R12, R20, R21, R22 = _matrix(a, b, r0, r1, r2, t2)
        y3, y4, y5, y6, y7, y8 = y[3, f], y[4, f], y[5, f], y[6, f], y[7, f], y[8, f]
        m00 = R00 * y3 + R01 * y5 + R02 * y7
        m01 = R00 * y4 + R01 * y6 + R02 * y8
        m10 = R10 * y3 + R11 * y5 + R12 * y7
        m11 = R10 * y4 + R11 * y6 + R12 * y8
        m20 = R20 * y3 + R21 * y5 + R22 * y7
        m21 = R20 * y4 + R21 * y6 + R22 * y8
        m[0, f], m[1, f], m[2, f], m[3, f], m[4, f], m[5, f] = m00, m01, m10, m11, m20, m21
        fwf[f] += at * (m00 * m00 + m01 * m01 + m10 * m10 + m11 * m11 + m20 * m20 + m21 * m21)
    if want_state:
        for i in range(3):
            for f in range(T):
                st[i, f] = y[i, f]
    for l in range(3):
        v = tri[t, l]
        c0, c1 = coef[t, 0, l], coef[t, 1, l]
        for c in range(3):
            for f in range(T):
                rhs[v, c, f] += c0 * m[2 * c, f] + c1 * m[2 * c + 1, f]


@njit(cache=True, nogil=True)
def residual(St, x, tri, g, area, E2):
    """Energy ``sum a |D(x) - Q|^2`` (T,) and ``grad (T, K)``, over the active triangles.

    ``grad[f, k] = sum_t <dQ_t/dw_k, a_t (D_t(x) - Q_t)>``: per triangle the residual's
    contraction ``z (9, T)`` with the derivatives of the blend, summed against the examples
    ``E2 (ma*9, K)`` by one matrix product per :data:`TRIANGLE_BLOCK` triangles. ``St`` from
    :func:`blend_rhs`, ``x (n, 3, T)``, ``g (ma, 2, 3)`` the unweighted coefficients.
    """
    ma, T = St.shape[0], St.shape[2]
    energy = np.zeros(T)
    grad = np.zeros((T, E2.shape[1]))
    zb = np.empty((TRIANGLE_BLOCK, 9, T))
    for t0 in range(0, ma, TRIANGLE_BLOCK):
        t1 = min(ma, t0 + TRIANGLE_BLOCK)
        for t in range(t0, t1):
            at = area[t]
            st = St[t]
            z9 = zb[t - t0]
            v0, v1, v2 = tri[t, 0], tri[t, 1], tri[t, 2]
            g00, g01, g02 = g[t, 0, 0], g[t, 0, 1], g[t, 0, 2]
            g10, g11, g12 = g[t, 1, 0], g[t, 1, 1], g[t, 1, 2]
            for f in range(T):
                r0, r1, r2 = st[0, f], st[1, f], st[2, f]
                t2 = r0 * r0 + r1 * r1 + r2 * r2
                a, b, c3 = st[3, f], st[4, f], st[5, f]
                R00, R01, R02, R10, R11, R12, R20, R21, R22 = _matrix(a, b, r0, r1, r2, t2)
                J00, J01, J02, J10, J11, J12, J20, J21, J22 = _matrix(b, c3, r0, r1, r2, t2)
                x00, x01, x02 = x[v0, 0, f], x[v1, 0, f], x[v2, 0, f]
                x10, x11, x12 = x[v0, 1, f], x[v1, 1, f], x[v2, 1, f]
                x20, x21, x22 = x[v0, 2, f], x[v1, 2, f], x[v2, 2, f]
                q00, q01, q10, q11, q20, q21 = st[6, f], st[7, f], st[8, f], st[9, f], st[10, f], st[11, f]
                d00 = g00 * x00 + g01 * x01 + g02 * x02 - q00
                d01 = g10 * x00 + g11 * x01 + g12 * x02 - q01
                d10 = g00 * x10 + g01 * x11 + g02 * x12 - q10
                d11 = g10 * x10 + g11 * x11 + g12 * x12 - q11
                d20 = g00 * x20 + g01 * x21 + g02 * x22 - q20
                d21 = g10 * x20 + g11 * x21 + g12 * x22 - q21
                energy[f] += at * (d00 * d00 + d01 * d01 + d10 * d10 + d11 * d11 + d20 * d20 + d21 * d21)
                e00, e01, e10, e11, e20, e21 = at * d00, at * d01, at * d10, at * d11, at * d20, at * d21
                # <[omega_k]_x Q, e> = omega_k . sum_j q_j x e_j and omega_k = Jl log_k
                z0 = q10 * e20 - q20 * e10 + q11 * e21 - q21 * e11
                z1 = q20 * e00 - q00 * e20 + q21 * e01 - q01 * e21
                z2 = q00 * e10 - q10 * e00 + q01 * e11 - q11 * e01
                z9[0, f] = J00 * z0 + J10 * z1 + J20 * z2
                z9[1, f] = J01 * z0 + J11 * z1 + J21 * z2
                z9[2, f] = J02 * z0 + J12 * z1 + J22 * z2
                # <R (S_k B), e> = <S_k B, R^T e>
                z9[3, f] = R00 * e00 + R10 * e10 + R20 * e20
                z9[4, f] = R00 * e01 + R10 * e11 + R20 * e21
                z9[5, f] = R01 * e00 + R11 * e10 + R21 * e20
                z9[6, f] = R01 * e01 + R11 * e11 + R21 * e21
                z9[7, f] = R02 * e00 + R12 * e10 + R22 * e20
                z9[8, f] = R02 * e01 + R12 * e11 + R22 * e21
        grad += np.dot(zb[:t1 - t0].reshape(((t1 - t0) * 9, T)).T, E2[9 * t0:9 * t1])
    return energy, grad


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
def schur_terms(E2, Wt, tri, coef, area, n):
    """The blend's derivatives for the Schur complement: ``jtj (T, K, K)`` and ``gtwj (n, 3, T, K)``.

    ``jtj[f] = sum_t a_t <dQ_t/dw_k, dQ_t/dw_l>`` and ``gtwj = G^T A dQ/dw`` over the active
    triangles, ``Q = R(r) S(w) B`` (``dQ/dw_k = [omega_k]_x Q + R S_k B``, ``omega_k = J_l(r)
    log R_k``). Arguments as in :func:`blend_rhs`. A Schur complement is computed for a few
    frames at a time, so the loops run over the examples (contiguous in ``E2``), not the
    frames; ``jtj`` is summed by one matrix product per frame and :data:`TRIANGLE_BLOCK`
    triangles (the per-frame Jacobian ``(6 ma, K)`` is never formed whole).
    """
    ma, T = tri.shape[0], Wt.shape[1]
    K = E2.shape[1]
    E3 = E2.reshape((ma, 9, K))
    jtj = np.zeros((T, K, K))
    gtwj = np.zeros((n, 3, T, K))
    Jb = np.empty((T, 6 * TRIANGLE_BLOCK, K))
    jk = np.empty((6, K))
    for t0 in range(0, ma, TRIANGLE_BLOCK):
        t1 = min(ma, t0 + TRIANGLE_BLOCK)
        Yb = np.dot(E2[9 * t0:9 * t1], Wt).reshape((t1 - t0, 9, T))
        for t in range(t0, t1):
            e = E3[t]
            sa = np.sqrt(area[t])
            for f in range(T):
                r0, r1, r2 = Yb[t - t0, 0, f], Yb[t - t0, 1, f], Yb[t - t0, 2, f]
                t2 = r0 * r0 + r1 * r1 + r2 * r2
                a, b, c3 = rodrigues(t2)
                R00, R01, R02, R10, R11, R12, R20, R21, R22 = _matrix(a, b, r0, r1, r2, t2)
                J00, J01, J02, J10, J11, J12, J20, J21, J22 = _matrix(b, c3, r0, r1, r2, t2)
                y3, y4, y5 = Yb[t - t0, 3, f], Yb[t - t0, 4, f], Yb[t - t0, 5, f]
                y6, y7, y8 = Yb[t - t0, 6, f], Yb[t - t0, 7, f], Yb[t - t0, 8, f]
                q00 = R00 * y3 + R01 * y5 + R02 * y7
                q01 = R00 * y4 + R01 * y6 + R02 * y8
                q10 = R10 * y3 + R11 * y5 + R12 * y7
                q11 = R10 * y4 + R11 * y6 + R12 * y8
                q20 = R20 * y3 + R21 * y5 + R22 * y7
                q21 = R20 * y4 + R21 * y6 + R22 * y8
                for k in range(K):
                    o0 = J00 * e[0, k] + J01 * e[1, k] + J02 * e[2, k]
                    o1 = J10 * e[0, k] + J11 * e[1, k] + J12 * e[2, k]
                    o2 = J20 * e[0, k] + J21 * e[1, k] + J22 * e[2, k]
                    # rows (c, j) of [omega_k]_x Q + R (S_k B)
                    jk[0, k] = o1 * q20 - o2 * q10 + R00 * e[3, k] + R01 * e[5, k] + R02 * e[7, k]
                    jk[1, k] = o1 * q21 - o2 * q11 + R00 * e[4, k] + R01 * e[6, k] + R02 * e[8, k]
                    jk[2, k] = o2 * q00 - o0 * q20 + R10 * e[3, k] + R11 * e[5, k] + R12 * e[7, k]
                    jk[3, k] = o2 * q01 - o0 * q21 + R10 * e[4, k] + R11 * e[6, k] + R12 * e[8, k]
                    jk[4, k] = o0 * q10 - o1 * q00 + R20 * e[3, k] + R21 * e[5, k] + R22 * e[7, k]
                    jk[5, k] = o0 * q11 - o1 * q01 + R20 * e[4, k] + R21 * e[6, k] + R22 * e[8, k]
                row = 6 * (t - t0)
                for r in range(6):
                    for k in range(K):
                        Jb[f, row + r, k] = sa * jk[r, k]
                for l in range(3):
                    v = tri[t, l]
                    c0, c1 = coef[t, 0, l], coef[t, 1, l]
                    for c in range(3):
                        for k in range(K):
                            gtwj[v, c, f, k] += c0 * jk[2 * c, k] + c1 * jk[2 * c + 1, k]
        rows = 6 * (t1 - t0)
        for f in range(T):
            jtj[f] += np.dot(Jb[f, :rows].T, Jb[f, :rows])
    return jtj, gtwj
