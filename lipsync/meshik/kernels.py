"""numba kernels of :mod:`lipsync.meshik.energy`: the per-triangle nonlinear blend and its derivatives.

Layouts. ``W (T, K)`` weights of T frames. The active triangles are taken in blocks of
:data:`TRIANGLE_BLOCK`; the per-triangle arrays (``tri``, ``coef``, ``g``, ``area``) are
zero-padded to whole blocks (:func:`triangle_blocks`; a padded triangle has zero area and
coefficients and adds nothing). ``E2 (nb, 9 B, K)`` (:func:`example_blocks`): per block, per
component and triangle (component-major), per example the rotation vector ``log R_k`` (3) and
``S_k B`` (3x2, row-major). The blends of a block's triangles for all frames (blended rotation
vector ``r`` and stretch ``S(w) B``) are one BLAS product ``E2[b] @ W.T``, which comes out
structure-of-arrays: row ``i`` holds component ``i`` of all (triangle, frame) pairs. So do the
work rows of the kernels, so their loops run over a block's ``B x S`` pairs, long and
contiguous, and the compiler vectorises them. ``S`` is the number of frame slots (``T``
rounded up to :data:`FRAME_SLOTS`, padded frames have zero weights), a compile-time
constant of the kernels (:func:`_frame_kernels` builds one set per ``S``): with a constant
row length the rows' offsets are constants, which the vectoriser needs to prove that the
loops' loads and stores do not overlap (with runtime offsets it gives up, and the loops run
scalar).

``E2`` (``9 K`` numbers a triangle: tens of MB on a head; ``python -m lipsync.bench meshik``
records its size and the kernels' time a frame) is read once a pass, block by block, and used
twice while the block is in cache: :func:`residual` forms the blend again rather than reading
back a state stored by :func:`blend_rhs` (12 numbers per triangle and frame, written and read
back: more memory traffic than another read of ``E2`` from 8 frames on, and slower when
measured). Per-frame vertex arrays are vertex-major ``(n, 3, T)`` (the solver's
right-hand-side layout).

The kernels are serial and release the GIL: numba's own thread pool made them slower when
other processes shared the cores; :meth:`lipsync.meshik.MeshIK.blend` and
:meth:`~lipsync.meshik.MeshIK.solve` share frames out over threads instead.
"""

import numpy as np
from numba import njit

#: Triangles per block: a block's work rows (36 rows of 128 x S numbers, 1.2 MB at S = 32) and
#: its slice of the examples are meant to stay within a core's 2nd-level cache (the bench records
#: the machine's); 256 triangles were as fast at few frames and slower at 32.
TRIANGLE_BLOCK = 128

#: The frame counts the kernels are compiled for (each is compiled on first use, then comes
#: from numba's cache); a call takes the smallest that holds its frames,
#: more than 64 frames are split into several calls.
FRAME_SLOTS = (2, 4, 8, 12, 16, 24, 32, 48, 64)

#: Below this squared angle (rad^2) the Rodrigues coefficients come from their Taylor series,
#: truncated where the next term is below 1e-19 (exact in double precision); above, from
#: sin/cos. Over 99 % of the blended rotations of a face are this small.
SERIES_T2 = 0.25


def example_blocks(Et):
    """The examples' per-triangle data ``Et (ma, K, 9)`` in the kernels' layout ``(nb, 9 B, K)``."""
    Et = np.asarray(Et, dtype=np.float64)
    ma, K, _ = Et.shape
    nb = -(-ma // TRIANGLE_BLOCK)
    E = np.zeros((nb * TRIANGLE_BLOCK, 9, K))
    E[:ma] = Et.transpose(0, 2, 1)
    return np.ascontiguousarray(E.reshape(nb, TRIANGLE_BLOCK, 9, K).transpose(0, 2, 1, 3)
                                .reshape(nb, 9 * TRIANGLE_BLOCK, K))


def triangle_blocks(a):
    """A per-triangle array, zero-padded along its first axis to whole blocks."""
    a = np.asarray(a)
    out = np.zeros((-(-len(a) // TRIANGLE_BLOCK) * TRIANGLE_BLOCK,) + a.shape[1:], dtype=a.dtype)
    out[:len(a)] = a
    return out


def frame_slots(T):
    """The smallest of :data:`FRAME_SLOTS` that holds ``T`` frames."""
    for S in FRAME_SLOTS:
        if T <= S:
            return S
    raise ValueError(f"{T} frames: at most {FRAME_SLOTS[-1]} per kernel call")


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


@njit(cache=True, inline="always")
def _slots(W, S):
    """``W (T, K)`` transposed into ``(K, S)``, the frames beyond T zero."""
    T, K = W.shape
    Wt = np.zeros((K, S))
    for f in range(T):
        for k in range(K):
            Wt[k, f] = W[f, k]
    return Wt


@njit(cache=True, inline="always")
def _blend_rows(y, work, L):
    """The blend of a block's rows (length ``L``, a constant in the kernels that inline this).

    ``y (9 L)``: ``r`` (3 rows) and ``S(w) B`` (6). Into ``work (10 L)``: the Rodrigues
    coefficients ``a, b, c`` (3), ``Q = R(r) S(w) B`` (6, row-major) and ``|Q|^2``.
    """
    for j in range(L):
        r0, r1, r2 = y[j], y[L + j], y[2 * L + j]
        a, b, c3 = _series(r0 * r0 + r1 * r1 + r2 * r2)
        work[j] = a
        work[L + j] = b
        work[2 * L + j] = c3
    for j in range(L):
        r0, r1, r2 = y[j], y[L + j], y[2 * L + j]
        t2 = r0 * r0 + r1 * r1 + r2 * r2
        if t2 >= SERIES_T2:
            work[j], work[L + j], work[2 * L + j] = rodrigues(t2)
    for j in range(L):
        r0, r1, r2 = y[j], y[L + j], y[2 * L + j]
        t2 = r0 * r0 + r1 * r1 + r2 * r2
        R00, R01, R02, R10, R11, R12, R20, R21, R22 = _matrix(work[j], work[L + j], r0, r1, r2, t2)
        y3, y4, y5, y6, y7, y8 = y[3 * L + j], y[4 * L + j], y[5 * L + j], y[6 * L + j], y[7 * L + j], y[8 * L + j]
        m00 = R00 * y3 + R01 * y5 + R02 * y7
        m01 = R00 * y4 + R01 * y6 + R02 * y8
        m10 = R10 * y3 + R11 * y5 + R12 * y7
        m11 = R10 * y4 + R11 * y6 + R12 * y8
        m20 = R20 * y3 + R21 * y5 + R22 * y7
        m21 = R20 * y4 + R21 * y6 + R22 * y8
        work[3 * L + j] = m00
        work[4 * L + j] = m01
        work[5 * L + j] = m10
        work[6 * L + j] = m11
        work[7 * L + j] = m20
        work[8 * L + j] = m21
        work[9 * L + j] = m00 * m00 + m01 * m01 + m10 * m10 + m11 * m11 + m20 * m20 + m21 * m21


@njit(cache=True, inline="always")
def _residual_rows(y, work, dx, z, L):
    """The residual of a block's rows: from :func:`_blend_rows`' ``y``, ``work`` and ``dx (7 L)``
    (``D_t(x)`` (6 rows), the area), into ``z (10 L)`` the area-weighted residual's
    contraction with the blend's derivatives (9) and the energy ``a |D(x) - Q|^2``."""
    for j in range(L):
        r0, r1, r2 = y[j], y[L + j], y[2 * L + j]
        t2 = r0 * r0 + r1 * r1 + r2 * r2
        a, b, c3 = work[j], work[L + j], work[2 * L + j]
        R00, R01, R02, R10, R11, R12, R20, R21, R22 = _matrix(a, b, r0, r1, r2, t2)
        J00, J01, J02, J10, J11, J12, J20, J21, J22 = _matrix(b, c3, r0, r1, r2, t2)
        q00, q01, q10 = work[3 * L + j], work[4 * L + j], work[5 * L + j]
        q11, q20, q21 = work[6 * L + j], work[7 * L + j], work[8 * L + j]
        d00 = dx[j] - q00
        d01 = dx[L + j] - q01
        d10 = dx[2 * L + j] - q10
        d11 = dx[3 * L + j] - q11
        d20 = dx[4 * L + j] - q20
        d21 = dx[5 * L + j] - q21
        at = dx[6 * L + j]
        e00, e01, e10, e11, e20, e21 = at * d00, at * d01, at * d10, at * d11, at * d20, at * d21
        z[9 * L + j] = e00 * d00 + e01 * d01 + e10 * d10 + e11 * d11 + e20 * d20 + e21 * d21
        # <[omega_k]_x Q, e> = omega_k . sum_j q_j x e_j and omega_k = Jl log_k
        z0 = q10 * e20 - q20 * e10 + q11 * e21 - q21 * e11
        z1 = q20 * e00 - q00 * e20 + q21 * e01 - q01 * e21
        z2 = q00 * e10 - q10 * e00 + q01 * e11 - q11 * e01
        z[j] = J00 * z0 + J10 * z1 + J20 * z2
        z[L + j] = J01 * z0 + J11 * z1 + J21 * z2
        z[2 * L + j] = J02 * z0 + J12 * z1 + J22 * z2
        # <R (S_k B), e> = <S_k B, R^T e>
        z[3 * L + j] = R00 * e00 + R10 * e10 + R20 * e20
        z[4 * L + j] = R00 * e01 + R10 * e11 + R20 * e21
        z[5 * L + j] = R01 * e00 + R11 * e10 + R21 * e20
        z[6 * L + j] = R01 * e01 + R11 * e11 + R21 * e21
        z[7 * L + j] = R02 * e00 + R12 * e10 + R22 * e20
        z[8 * L + j] = R02 * e01 + R12 * e11 + R22 * e21


_FRAME_KERNELS = {}


def _frame_kernels(S):
    """``(blend_rhs, residual)`` compiled for ``S`` frame slots: work rows of ``L = B S``.

    They write into output arguments and return nothing: returning arrays from several cached
    closures compiled in different processes failed to load (numba 0.68 boxed the result with
    a missing dtype, "NRT_adapt_ndarray_to_python: descr is NULL").
    """
    if S in _FRAME_KERNELS:
        return _FRAME_KERNELS[S]
    B = TRIANGLE_BLOCK
    L = B * S

    @njit(cache=True, nogil=True)
    def blend_rhs(E2, W, tri, coef, area, g0, rhs, fwf):
        T = W.shape[0]
        Wt = _slots(W, S)
        s = np.zeros(T)
        for f in range(T):
            s[f] = W[f].sum()
        for v in range(g0.shape[0]):
            for c in range(3):
                for f in range(T):
                    rhs[v, c, f] = g0[v, c] * s[f]
        fwf[:] = 0.0
        y = np.empty((9 * B, S))
        yf = y.reshape(-1)
        work = np.empty(10 * L)
        for blk in range(E2.shape[0]):
            np.dot(E2[blk], Wt, y)
            _blend_rows(yf, work, L)
            for u in range(B):
                t = blk * B + u
                at = area[t]
                for f in range(T):
                    fwf[f] += at * work[9 * L + u * S + f]
                for l in range(3):
                    v = tri[t, l]
                    c0, c1 = coef[t, 0, l], coef[t, 1, l]
                    for c in range(3):
                        p = (3 + 2 * c) * L + u * S
                        for f in range(T):
                            rhs[v, c, f] += c0 * work[p + f] + c1 * work[p + L + f]

    @njit(cache=True, nogil=True)
    def residual(E2, W, x, tri, g, area, energy, grad):
        T, K = W.shape
        Wt = _slots(W, S)
        energy[:] = 0.0
        gs = np.zeros((S, K))
        y = np.empty((9 * B, S))
        yf = y.reshape(-1)
        work = np.empty(10 * L)
        dx = np.zeros(7 * L)  # the frames beyond T stay 0
        z = np.empty((10 * B, S))
        zf = z.reshape(-1)
        for blk in range(E2.shape[0]):
            np.dot(E2[blk], Wt, y)
            _blend_rows(yf, work, L)
            for u in range(B):
                t = blk * B + u
                v0, v1, v2 = tri[t, 0], tri[t, 1], tri[t, 2]
                g00, g01, g02 = g[t, 0, 0], g[t, 0, 1], g[t, 0, 2]
                g10, g11, g12 = g[t, 1, 0], g[t, 1, 1], g[t, 1, 2]
                for c in range(3):
                    p = 2 * c * L + u * S
                    for f in range(T):
                        xa, xb, xc = x[v0, c, f], x[v1, c, f], x[v2, c, f]
                        dx[p + f] = g00 * xa + g01 * xb + g02 * xc
                        dx[p + L + f] = g10 * xa + g11 * xb + g12 * xc
                at = area[t]
                for f in range(S):
                    dx[6 * L + u * S + f] = at
            _residual_rows(yf, work, dx, zf, L)
            for u in range(B):
                for f in range(T):
                    energy[f] += zf[9 * L + u * S + f]
            gs += np.dot(z[:9 * B].T, E2[blk])
        grad[:] = gs[:T]

    _FRAME_KERNELS[S] = blend_rhs, residual
    return _FRAME_KERNELS[S]


def blend_rhs(E2, W, tri, coef, area, g0, rhs):
    """``G^T A M(w) B`` (n, 3, T) into ``rhs`` and ``sum_t a_t |M B|^2`` (T,), active triangles.

    ``E2`` from :func:`example_blocks`, ``W (T, K)`` the weights, ``tri``, ``coef (ma', 2, 3)``
    (the area-weighted gradient coefficients) and ``area`` padded (:func:`triangle_blocks`);
    the static triangles add ``s_f g0`` (``g0 (n, 3)``, ``s`` the weight sums). Returns
    ``(rhs, fwf)``.
    """
    W = np.ascontiguousarray(W, dtype=np.float64)
    T, top = len(W), FRAME_SLOTS[-1]
    fwf = np.empty(T)
    if T <= top:
        _frame_kernels(frame_slots(T))[0](E2, W, tri, coef, area, g0, rhs, fwf)
        return rhs, fwf
    for i in range(0, T, top):
        part = np.empty(rhs.shape[:2] + (min(top, T - i),))
        _frame_kernels(frame_slots(part.shape[2]))[0](E2, W[i:i + top], tri, coef, area, g0, part, fwf[i:i + top])
        rhs[:, :, i:i + top] = part
    return rhs, fwf


def residual(E2, W, x, tri, g, area):
    """Energy ``sum a |D(x) - Q|^2`` (T,) and ``grad (T, K)`` over the active triangles, ``Q = M B``.

    ``grad[f, k] = sum_t <dQ_t/dw_k, a_t (D_t(x) - Q_t)>``: per triangle the residual's
    contraction ``z (9)`` with the derivatives of the blend, summed against the examples by one
    matrix product per block. ``x (n, 3, T)``; ``g (ma', 2, 3)`` the unweighted coefficients;
    the rest as in :func:`blend_rhs`.
    """
    W = np.ascontiguousarray(W, dtype=np.float64)
    T, top = len(W), FRAME_SLOTS[-1]
    energy, grad = np.empty(T), np.empty((T, W.shape[1]))
    for i in range(0, T, top):
        j = min(T, i + top)
        _frame_kernels(frame_slots(j - i))[1](E2, W[i:j], np.ascontiguousarray(x[:, :, i:j]), tri, g, area,
                                              energy[i:j], grad[i:j])
    return energy, grad


@njit(cache=True, nogil=True)
def static_residual(x, s, tri, g, area, B):
    """Static triangles (target ``s B``): energy (T,) and ``sum a <D(x) - s B, B>`` (T,)."""
    T = x.shape[2]
    energy = np.zeros(T)
    grad = np.zeros(T)
    for t in range(tri.shape[0]):
        at = area[t]
        v0, v1, v2 = tri[t, 0], tri[t, 1], tri[t, 2]
        for c in range(3):
            for j in range(2):
                g0, g1, g2, bcj = g[t, j, 0], g[t, j, 1], g[t, j, 2], B[t, c, j]
                for f in range(T):
                    d = g0 * x[v0, c, f] + g1 * x[v1, c, f] + g2 * x[v2, c, f] - s[f] * bcj
                    energy[f] += at * d * d
                    grad[f] += at * d * bcj
    return energy, grad


def example_columns(E2):
    """The examples in :func:`schur_terms`' layout ``(nb, 9, K, B)``: per block, component and
    example, the block's triangles contiguous (:func:`example_blocks` has them per component
    and triangle, the examples contiguous)."""
    nb, _, K = E2.shape
    return np.ascontiguousarray(E2.reshape(nb, 9, TRIANGLE_BLOCK, K).transpose(0, 1, 3, 2))


@njit(cache=True, nogil=True)
def schur_terms(Et, W, tri, coef, area, init):
    """The blend's derivatives for the Schur complement: ``jtj (T, K, K)`` and ``gtwj (n, T, 3, K)``.

    ``jtj[f] = sum_t a_t <dQ_t/dw_k, dQ_t/dw_l>`` and ``gtwj[:, f] = init + G^T A dQ/dw`` over
    the active triangles, ``Q = R(r) S(w) B`` (``dQ/dw_k = [omega_k]_x Q + R S_k B``, ``omega_k =
    J_l(r) log R_k``); ``init (n, 3, K)`` holds what every frame shares (the static triangles'
    part, and the caller's terms), so the caller makes no pass of its own over ``gtwj``, whose
    rows are the solver's right-hand sides, a frame's columns together. ``Et`` from
    :func:`example_columns`; the other arguments as in :func:`blend_rhs`.

    A Schur complement is computed for a few frames at a time, so the work rows run over a
    block's triangles, one frame at a time: the blend, the rotation and its Jacobian, then
    per example the derivative's 6 rows. Those are transposed into the block's Jacobian
    ``(6 B, K)`` (rows per triangle, scaled by the root of its area), which one matrix
    product adds to ``jtj`` and whose rows are added to ``gtwj`` at the triangle's vertices.
    """
    B = TRIANGLE_BLOCK
    T, K = W.shape
    n = init.shape[0]
    jtj = np.zeros((T, K, K))
    gtwj = np.empty((n, T, 3, K))
    for v in range(n):
        for f in range(T):
            gtwj[v, f] = init[v]
    y = np.empty((9, B))
    yf = y.reshape(-1)
    work = np.empty(10 * B)  # _blend_rows': the Rodrigues coefficients, R S(w) B, |R S(w) B|^2
    m = np.empty((18, B))  # R (9), J_l (9)
    jk = np.empty((K, 6, B))
    Jb = np.empty((6 * B, K))
    sa = np.empty(B)
    for blk in range(Et.shape[0]):
        Eb = Et[blk]
        for u in range(B):
            sa[u] = np.sqrt(area[blk * B + u])
        for f in range(T):
            for i in range(9):
                for u in range(B):
                    y[i, u] = 0.0
                for k in range(K):
                    wk = W[f, k]
                    for u in range(B):
                        y[i, u] += wk * Eb[i, k, u]
            _blend_rows(yf, work, B)
            for u in range(B):
                r0, r1, r2 = y[0, u], y[1, u], y[2, u]
                t2 = r0 * r0 + r1 * r1 + r2 * r2
                a, b, c3 = work[u], work[B + u], work[2 * B + u]
                m[0, u], m[1, u], m[2, u], m[3, u], m[4, u], m[5, u], m[6, u], m[7, u], m[8, u] = \
                    _matrix(a, b, r0, r1, r2, t2)
                m[9, u], m[10, u], m[11, u], m[12, u], m[13, u], m[14, u], m[15, u], m[16, u], m[17, u] = \
                    _matrix(b, c3, r0, r1, r2, t2)
            for k in range(K):
                for u in range(B):
                    R00, R01, R02, R10, R11 = m[0, u], m[1, u], m[2, u], m[3, u], m[4, u]
                    R12, R20, R21, R22 = m[5, u], m[6, u], m[7, u], m[8, u]
                    q00, q01, q10 = work[3 * B + u], work[4 * B + u], work[5 * B + u]
                    q11, q20, q21 = work[6 * B + u], work[7 * B + u], work[8 * B + u]
                    e0, e1, e2, e3, e4 = Eb[0, k, u], Eb[1, k, u], Eb[2, k, u], Eb[3, k, u], Eb[4, k, u]
                    e5, e6, e7, e8 = Eb[5, k, u], Eb[6, k, u], Eb[7, k, u], Eb[8, k, u]
                    o0 = m[9, u] * e0 + m[10, u] * e1 + m[11, u] * e2
                    o1 = m[12, u] * e0 + m[13, u] * e1 + m[14, u] * e2
                    o2 = m[15, u] * e0 + m[16, u] * e1 + m[17, u] * e2
                    # rows (c, j) of [omega_k]_x Q + R (S_k B)
                    jk[k, 0, u] = o1 * q20 - o2 * q10 + R00 * e3 + R01 * e5 + R02 * e7
                    jk[k, 1, u] = o1 * q21 - o2 * q11 + R00 * e4 + R01 * e6 + R02 * e8
                    jk[k, 2, u] = o2 * q00 - o0 * q20 + R10 * e3 + R11 * e5 + R12 * e7
                    jk[k, 3, u] = o2 * q01 - o0 * q21 + R10 * e4 + R11 * e6 + R12 * e8
                    jk[k, 4, u] = o0 * q10 - o1 * q00 + R20 * e3 + R21 * e5 + R22 * e7
                    jk[k, 5, u] = o0 * q11 - o1 * q01 + R20 * e4 + R21 * e6 + R22 * e8
            for u in range(B):
                for r in range(6):
                    for k in range(K):
                        Jb[6 * u + r, k] = sa[u] * jk[k, r, u]
            jtj[f] += np.dot(Jb.T, Jb)
            for u in range(B):
                if sa[u] == 0.0:  # a padded triangle
                    continue
                t = blk * B + u
                unscale = 1.0 / sa[u]
                for l in range(3):
                    rows = gtwj[tri[t, l], f]  # (3, K): a view, so the loop below indexes two axes
                    c0, c1 = coef[t, 0, l] * unscale, coef[t, 1, l] * unscale
                    for c in range(3):
                        r = 6 * u + 2 * c
                        for k in range(K):
                            rows[c, k] += c0 * Jb[r, k] + c1 * Jb[r + 1, k]
    return jtj, gtwj
