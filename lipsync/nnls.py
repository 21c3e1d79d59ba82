"""Non-negative least squares of many frames against one set of shapes.

For frame j with features ``f_j`` (D,) and shapes ``S`` (K, D) the weights are

    w_j = argmin_{w >= 0} || f_j - S^T w ||^2

(Lawson-Hanson NNLS, :func:`scipy.optimize.nnls`). The K x D problem is first reduced by one
QR factorisation of ``S^T`` shared by all frames, so each frame solves a K x K NNLS. The
primitive of Eq. 1 (:mod:`lipsync.blendfit`) and of the key-shape metrics
(:func:`lipsync.keyshapes.keyshape_metrics`).
"""

import numpy as np

from lipsync.errors import InputError


def nnls_weights(F, S):
    """Non-negative least-squares weights of the rows of ``S`` for every row of ``F``.

    Parameters
    ----------
    F : (N, D) float
        Frame features; rows with NaN/inf get NaN weights and residual.
    S : (K, D) float
        Key-shape features.

    Returns
    -------
    W : (N, K) float
        Weights, >= 0 (NaN for non-finite rows).
    residual : (N,) float
        ``||f_j - S^T w_j||`` (feature units).
    """
    from scipy.optimize import nnls

    F = np.atleast_2d(np.asarray(F, dtype=float))
    S = np.atleast_2d(np.asarray(S, dtype=float))
    if F.shape[1] != S.shape[1]:
        raise InputError(f"features have {F.shape[1]} dimensions, key-shapes {S.shape[1]}",
                         "key-shapes")
    if not np.isfinite(S).all():
        raise InputError("key-shape features are not finite", "key-shapes")
    N, K = len(F), len(S)
    ok = np.isfinite(F).all(axis=1)
    W = np.full((N, K), np.nan)
    # ||f - S^T w|| = ||Q^T f - R w|| + (part of f outside span S): one QR for all frames.
    Q, R = np.linalg.qr(S.T)
    B = F[ok] @ Q
    Wok = np.empty((len(B), K))
    for j, b in enumerate(B):
        Wok[j] = nnls(R, b, maxiter=50 * K)[0]
    W[ok] = Wok
    residual = np.full(N, np.nan)
    residual[ok] = np.linalg.norm(F[ok] - Wok @ S, axis=1)
    return W, residual
