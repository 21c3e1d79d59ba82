"""Deformation gradients of triangle meshes, their polar decomposition and rotation logs.

The feature space of MeshIK (Sumner, Zwicker, Gotsman & Popović 2005). For a rest mesh
``V (n,3)``, ``F (m,3)`` every triangle gets an orthonormal tangent frame ``B (3,2)`` and the
inverse ``Einv (2,2)`` of its two rest edges written in that frame. The deformation gradient of
a deformed copy ``x (n,3)`` restricted to the rest tangent plane is

    D_t(x) = [x1 - x0, x2 - x0] Einv_t            (3, 2), linear in x,

i.e. ``D_t = T_t B_t`` for the two-edge deformation gradient ``T_t = E E0^+`` (``E0^+`` the
pseudo-inverse of the rest edges). Stacked over triangles this is a sparse operator ``G`` of
shape ``(2m, n)`` applied to each coordinate column of ``x``; ``G^T diag(a) G`` (``a`` the rest
areas) is the cotangent Laplacian, so components and boundaries need no special care.

The examples' full 3x3 gradients use the deformed unit normal as a third edge,
``T = D B^T + n' n^T``, so ``T B = D`` (one-hot weights reproduce an example exactly) and
``det T > 0`` for every non-degenerate example triangle; a zero-area example triangle gets
``n' = 0`` and the SVD-based polar decomposition below still returns a proper rotation.
"""

import numpy as np
import scipy.sparse as sp

#: Below this angle (radians) the rotation formulas switch to their Taylor series.
SMALL_ANGLE = 1e-4


def triangle_frames(V, F):
    """Rest-triangle frames.

    Parameters
    ----------
    V : (n, 3) float
    F : (m, 3) int

    Returns
    -------
    B : (m, 3, 2) float
        Orthonormal basis of each triangle's plane (first axis along edge 0->1).
    N : (m, 3) float
        Unit normals, ``N = B[:, :, 0] x B[:, :, 1]``.
    Einv : (m, 2, 2) float
        Inverse of the rest edges ``[e1, e2]`` expressed in ``B``.
    area : (m,) float
        Rest areas (squared units of ``V``).
    """
    e1 = V[F[:, 1]] - V[F[:, 0]]
    e2 = V[F[:, 2]] - V[F[:, 0]]
    cross = np.cross(e1, e2)
    dbl = np.linalg.norm(cross, axis=1)
    len1 = np.linalg.norm(e1, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        n = cross / dbl[:, None]
        b1 = e1 / len1[:, None]
        b2 = np.cross(n, b1)
        B = np.stack([b1, b2], axis=2)
        x2 = np.einsum("ij,ij->i", e2, b1)
        y2 = dbl / len1  # = e2 . b2 > 0
        Einv = np.zeros((len(F), 2, 2))
        Einv[:, 0, 0] = 1.0 / len1
        Einv[:, 0, 1] = -x2 / (len1 * y2)
        Einv[:, 1, 1] = 1.0 / y2
    return B, n, Einv, dbl / 2.0


def gradient_coefficients(Einv):
    """Per-triangle weights of ``D[:, j] = sum_l g[t, j, l] x[F[t, l]]``.

    Parameters
    ----------
    Einv : (m, 2, 2) float
        Inverse of each triangle's two rest edges in its frame (:func:`triangle_frames`).

    Returns
    -------
    g : (m, 2, 3) float
    """
    g = np.empty((len(Einv), 2, 3))
    g[:, :, 0] = -(Einv[:, 0, :] + Einv[:, 1, :])
    g[:, :, 1] = Einv[:, 0, :]
    g[:, :, 2] = Einv[:, 1, :]
    return g


def gradient_operator(F, g, n):
    """Sparse ``G`` of shape (2m, n): row ``2t + j`` gives column j of ``D_t`` per coordinate.

    Parameters
    ----------
    F : (m, 3) int
        Triangles.
    g : (m, 2, 3) float
        From :func:`gradient_coefficients`.
    n : int
        Number of vertices.
    """
    m = len(F)
    rows = np.repeat(np.arange(2 * m), 3)
    cols = np.repeat(F, 2, axis=0).ravel()
    return sp.csr_matrix((g.ravel(), (rows, cols)), shape=(2 * m, n))


def deformation_gradients(G, x, B=None):
    """Deformation gradients of ``x (n, 3)``: ``(m, 3, 2)`` in-plane, or ``(m, 3, 3)`` given ``B``.

    Parameters
    ----------
    G : (2m, n) sparse
        From :func:`gradient_operator`.
    x : (n, 3) float
        Deformed vertices.
    B : (m, 3, 2) float, optional
        Each triangle's in-plane frame (:func:`triangle_frames`).
    """
    D = (G @ x).reshape(-1, 2, 3).transpose(0, 2, 1)
    return D if B is None else D @ B.transpose(0, 2, 1)


def example_gradients(X, F, B, N, Einv):
    """Full 3x3 deformation gradients of example meshes.

    Parameters
    ----------
    X : (K, n, 3) float
        Example vertex positions (rest topology).
    F, B, N, Einv
        Rest faces and :func:`triangle_frames` output.

    Returns
    -------
    T : (K, m, 3, 3) float
        ``T B = D(X_k)`` and ``T N = n'`` (unit deformed normal, 0 for a zero-area triangle).
    """
    e1 = X[:, F[:, 1]] - X[:, F[:, 0]]
    e2 = X[:, F[:, 2]] - X[:, F[:, 0]]
    D = np.einsum("kmci,mij->kmcj", np.stack([e1, e2], axis=3), Einv)
    cross = np.cross(e1, e2)
    dbl = np.linalg.norm(cross, axis=2, keepdims=True)
    scale = np.sum(e1 * e1 + e2 * e2, axis=2, keepdims=True)
    degenerate = dbl <= 1e-12 * scale
    nprime = np.where(degenerate, 0.0, cross / np.where(degenerate, 1.0, dbl))
    return D @ B.transpose(0, 2, 1) + nprime[..., :, None] * N[:, None, :]


def polar(T):
    """Polar decomposition ``T = R S`` of a batch of 3x3 matrices.

    ``R`` is a proper rotation (det +1) and ``S`` symmetric, also for singular or
    reflected ``T`` (then ``S`` has a zero or negative eigenvalue).

    Parameters
    ----------
    T : (..., 3, 3) float

    Returns
    -------
    R, S : (..., 3, 3) float
    """
    U, s, Vt = np.linalg.svd(T)
    d = np.sign(np.linalg.det(U @ Vt))
    d[d == 0] = 1.0
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    s = s.copy()
    s[..., 2] *= d
    R = U @ Vt
    S = np.einsum("...ji,...j,...jk->...ik", Vt, s, Vt)
    return R, 0.5 * (S + np.swapaxes(S, -1, -2))


def _quaternion(R):
    """Unit quaternions (w, x, y, z), w >= 0, of rotation matrices (..., 3, 3) (Shepperd)."""
    R = np.asarray(R, float)
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    cand = np.stack([tr, R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]], axis=-1)
    case = np.argmax(cand, axis=-1)
    q = np.empty(R.shape[:-2] + (4,))
    # one formula per largest-component case keeps the square root away from zero
    for c in range(4):
        sel = case == c
        if not sel.any():
            continue
        r = R[sel]
        if c == 0:
            s = np.sqrt(1.0 + r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]) * 2
            qs = [0.25 * s, (r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s,
                  (r[:, 1, 0] - r[:, 0, 1]) / s]
        elif c == 1:
            s = np.sqrt(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2]) * 2
            qs = [(r[:, 2, 1] - r[:, 1, 2]) / s, 0.25 * s, (r[:, 0, 1] + r[:, 1, 0]) / s,
                  (r[:, 0, 2] + r[:, 2, 0]) / s]
        elif c == 2:
            s = np.sqrt(1.0 + r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2]) * 2
            qs = [(r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 0, 1] + r[:, 1, 0]) / s, 0.25 * s,
                  (r[:, 1, 2] + r[:, 2, 1]) / s]
        else:
            s = np.sqrt(1.0 + r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1]) * 2
            qs = [(r[:, 1, 0] - r[:, 0, 1]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s,
                  (r[:, 1, 2] + r[:, 2, 1]) / s, 0.25 * s]
        q[sel] = np.stack(qs, axis=-1)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def rotation_log(R):
    """Rotation vectors (principal branch, angle in [0, pi]) of rotations (..., 3, 3) -> (..., 3)."""
    q = _quaternion(R)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    # angle / s -> 2 / w for small s; w >= 1/sqrt(2) there
    big = s > 1e-12
    factor = np.where(big, angle / np.where(big, s, 1.0), 2.0 / np.where(big, 1.0, q[..., 0]))
    return v * factor[..., None]


def _rodrigues_coefficients(theta):
    """sin(t)/t, (1-cos t)/t^2, (t - sin t)/t^3 with Taylor series near 0."""
    small = theta < SMALL_ANGLE
    t = np.where(small, 1.0, theta)
    t2 = theta * theta
    a = np.where(small, 1 - t2 / 6, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24, (1 - np.cos(t)) / (t * t))
    c = np.where(small, 1 / 6 - t2 / 120, (t - np.sin(t)) / (t * t * t))
    return a, b, c


def skew(r):
    """Cross-product matrices ``[r]_x`` of vectors (..., 3) -> (..., 3, 3)."""
    K = np.zeros(r.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -r[..., 2], r[..., 1]
    K[..., 1, 0], K[..., 1, 2] = r[..., 2], -r[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -r[..., 1], r[..., 0]
    return K


def rotation_exp(r):
    """Rotation matrices (..., 3, 3) of rotation vectors (..., 3) (Rodrigues)."""
    a, b, _ = _rodrigues_coefficients(np.linalg.norm(r, axis=-1))
    K = skew(r)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


def left_jacobian(r):
    """SO(3) left Jacobian: ``exp(r + e) = exp(J(r) e) exp(r) + O(e^2)``; (..., 3) -> (..., 3, 3)."""
    _, b, c = _rodrigues_coefficients(np.linalg.norm(r, axis=-1))
    K = skew(r)
    return np.eye(3) + b[..., None, None] * K + c[..., None, None] * (K @ K)


def consistent_logs(logs, half_turn=np.pi / 2):
    """Pick one branch of log R per example so that blends across examples are consistent.

    ``theta u`` and ``(theta - 2 pi) u`` are both logs of one rotation. Near a half-turn the
    principal branch flips its axis between examples that rotate a triangle by ~pi about
    nearly the same axis, and their blend would pass through the identity. For each triangle
    the example with the largest angle is the reference; every other example whose angle
    exceeds ``half_turn`` takes the branch closest to that reference. Small rotations keep
    the principal branch (so blends with the rest stay small).

    Parameters
    ----------
    logs : (K, m, 3) float
        Principal rotation vectors.

    Returns
    -------
    (K, m, 3) float
    """
    angle = np.linalg.norm(logs, axis=-1)
    ref = np.take_along_axis(logs, np.argmax(angle, axis=0)[None, :, None], axis=0)[0]
    unit = logs / np.where(angle > 0, angle, 1.0)[..., None]
    other = logs - 2 * np.pi * unit
    closer = np.linalg.norm(other - ref, axis=-1) < np.linalg.norm(logs - ref, axis=-1)
    flip = closer & (angle > half_turn)
    return np.where(flip[..., None], other, logs)


def nonlinear_blend(weights, logs, S, with_jacobian=False):
    """Reference (numpy) nonlinear blend ``M(w) = exp(sum_k w_k log R_k) sum_k w_k S_k``.

    Parameters
    ----------
    weights : (T, K) float
    logs : (K, m, 3) float
        Rotation vectors of the examples' rotations.
    S : (K, m, 3, 3) float
        Symmetric stretch parts.
    with_jacobian : bool
        Also return ``dM/dw``.

    Returns
    -------
    M : (T, m, 3, 3) float
    dM : (T, m, K, 3, 3) float, only if ``with_jacobian``
        ``dM/dw_k = [J(r) log R_k]_x R S(w) + R S_k`` with ``J`` the left Jacobian.
    """
    weights = np.atleast_2d(np.asarray(weights, float))
    r = np.einsum("tk,kmi->tmi", weights, logs)
    Sw = np.einsum("tk,kmij->tmij", weights, S)
    R = rotation_exp(r)
    M = R @ Sw
    if not with_jacobian:
        return M
    omega = np.einsum("tmij,kmj->tmki", left_jacobian(r), logs)
    dM = skew(omega) @ M[:, :, None] + np.einsum("tmij,kmjl->tmkil", R, S)
    return M, dM
