"""Blend fitting (Eq. 1): non-negative weights of the key-shapes for every frame.

For frame j with features ``f_j`` (D,) and key-shapes ``S`` (K, D) the weights are

    w_j = argmin_{w >= 0} || f_j - S^T w ||^2

(Lawson-Hanson NNLS, :func:`scipy.optimize.nnls`). The K x D problem is first reduced by one
QR factorisation of ``S^T`` shared by all frames, so each frame solves a K x K NNLS.

Errors are reported relative to the training set's spread:
``relative_error_j = ||f_j - S^T w_j|| / spread`` with ``spread`` the root mean squared
distance of the training features to their mean (``KeyShapes.feature_spread_``). 0 is a
perfect fit, 1 is as far as a typical frame is from the average frame.

Weights file (TSV, one per clip, :func:`save_weights` / :func:`load_weights`): columns
``frame`` (int, 0-based), ``time`` (s), ``w_0`` .. ``w_{K-1}``, ``residual`` (the L2
residual in feature units) and ``relative_error``. Frames that are not ``valid`` in the
frame record have NaN weights and residuals.
"""

from pathlib import Path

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


def fit_clip(frames, keyshapes, clip=None):
    """Eq. 1 weights of every frame of one clip.

    Parameters
    ----------
    frames : mapping or str or os.PathLike
        Frame record or frame NPZ path (``lipsync.tracking``).
    keyshapes : lipsync.keyshapes.KeyShapes
        Fitted (or loaded) key-shapes.
    clip : str, optional
        Clip id for error messages (default: the path).

    Returns
    -------
    pandas.DataFrame
        ``frame``, ``time``, ``w_0`` .. ``w_{K-1}``, ``residual``, ``relative_error``;
        NaN weights for invalid frames.

    Raises
    ------
    InputError
        The clip has no valid frame, or a valid frame has non-finite landmarks.
    """
    import pandas as pd

    if isinstance(frames, (str, Path)):
        from lipsync.keyshapes import load_frame_fields

        clip = str(frames) if clip is None else clip
        frames = load_frame_fields(frames)
    clip = "clip" if clip is None else clip
    F, ok = keyshapes.transform(frames, clip)
    if not ok.any():
        raise InputError("no valid frame to fit", clip)
    W, residual = nnls_weights(F, keyshapes.keyshapes_)
    T = len(F)
    time = np.asarray(frames["time"], dtype=float) if "time" in frames else np.full(T, np.nan)
    table = {"frame": np.arange(T), "time": time}
    table.update({f"w_{i}": W[:, i] for i in range(W.shape[1])})
    table["residual"] = residual
    table["relative_error"] = residual / keyshapes.feature_spread_
    return pd.DataFrame(table)


def save_weights(path, table):
    """Write a :func:`fit_clip` table as TSV, atomically."""
    from lipsync.atomic import atomic_path

    with atomic_path(path) as tmp:
        table.to_csv(tmp, sep="\t", index=False, float_format="%.9g", na_rep="nan")


def load_weights(path):
    """Read a weights TSV; returns ``(table, W)`` with ``W`` (T, K) float."""
    import pandas as pd

    try:
        table = pd.read_csv(path, sep="\t")
    except (OSError, ValueError) as exc:
        raise InputError(f"not a readable weights TSV: {exc}", path) from exc
    cols = [c for c in table.columns if c.startswith("w_")]
    if not cols or "frame" not in table:
        raise InputError("weights TSV lacks frame / w_* columns", path)
    cols.sort(key=lambda c: int(c[2:]))
    return table, table[cols].to_numpy(float)


def keyshape_metrics(keyshapes, features=None, random_state=0):
    """Reconstruction quality of the key-shapes against k-means and PCA with the same K.

    Parameters
    ----------
    keyshapes : lipsync.keyshapes.KeyShapes
    features : (N, D) float, optional
        Frames to evaluate (default: the training features ``keyshapes.train_features_``).
    random_state : int
        Seed of k-means.

    Returns
    -------
    dict
        ``K``, ``n_frames``, and for ``ap`` (key-shapes, NNLS), ``kmeans`` (K centroids,
        NNLS) and ``pca`` (K components, unconstrained, around the mean): ``mean`` and
        ``p95`` of the per-frame relative error; ``share_max_weight_ge_0_5`` and
        ``mean_weight_sum`` for the NNLS fits.
    """
    from sklearn.cluster import KMeans
    from sklearn.decomposition import PCA

    X = keyshapes.train_features_ if features is None else np.asarray(features, float)
    X = X[np.isfinite(X).all(axis=1)]
    K = keyshapes.n_keyshapes_
    spread = keyshapes.feature_spread_

    def summary(err, W=None):
        rel = err / spread
        out = {"mean": float(rel.mean()), "p95": float(np.percentile(rel, 95))}
        if W is not None:
            out["share_max_weight_ge_0_5"] = float((W.max(axis=1) >= 0.5).mean())
            out["mean_weight_sum"] = float(W.sum(axis=1).mean())
        return out

    W, res = nnls_weights(X, keyshapes.keyshapes_)
    result = {"K": int(K), "n_frames": int(len(X)),
              "error": "||f - f_hat|| / training feature spread", "ap": summary(res, W)}
    km = KMeans(n_clusters=K, n_init=3, random_state=random_state).fit(keyshapes.train_features_)
    Wk, resk = nnls_weights(X, km.cluster_centers_)
    result["kmeans"] = summary(resk, Wk)
    n_pca = min(K, X.shape[1], len(keyshapes.train_features_))
    pca = PCA(n_components=n_pca, random_state=random_state).fit(keyshapes.train_features_)
    rec = pca.inverse_transform(pca.transform(X))
    result["pca"] = summary(np.linalg.norm(X - rec, axis=1))
    result["pca"]["n_components"] = int(n_pca)
    return result


def fit_weights(frames_path, keyshapes, out_path, clip=None):
    """Whole ``fit_weights`` rule for one clip: weights TSV from a frame NPZ.

    Parameters
    ----------
    frames_path : str or os.PathLike
        The clip's frame NPZ.
    keyshapes : lipsync.keyshapes.KeyShapes or str or os.PathLike
        Key-shapes, or the key-shapes NPZ.
    out_path : str or os.PathLike
        Weights TSV (module docstring), written atomically.
    clip : str, optional
        Clip id for messages (default: the frame file's stem).

    Returns
    -------
    pandas.DataFrame
    """
    if isinstance(keyshapes, (str, Path)):
        from lipsync.keyshapes import load_keyshapes

        keyshapes = load_keyshapes(keyshapes)
    table = fit_clip(frames_path, keyshapes, clip=clip or Path(frames_path).stem)
    save_weights(out_path, table)
    return table
