"""Frame features for key-shape identification and blend fitting.

Every tracked training frame becomes one feature vector ``f_j``. Three kinds, chosen by
``FrameFeaturizer(kind=...)``:

``"landmarks"``
    The 59 mouth and jaw landmarks (``lipsync.landmarks.MOUTH_AND_JAW``) of the head-pose-free
    ``canonical`` landmarks (canonical cm, see :mod:`lipsync.tracking`), divided by the
    training set's median inter-ocular distance (outer eye corners) so that the features are
    in face-size units (177 dimensions). Not centred: a blend ``sum_i w_i S_i`` of key-shapes
    is then a blend of mouth shapes, and weights of an in-between frame sum to about 1.
``"appearance"``
    The aligned grayscale mouth crops ``(48, 96)`` scaled to [0, 1] and projected onto an
    orthonormal basis of span(PCA mean, first ``n_components`` PCA components) fitted on the
    training frames. The coordinates are *uncentred* (the mean direction is kept), so the
    Euclidean distance between two feature vectors is the pixel distance inside that subspace
    and a blend of features is a blend of images. ``n_components + 1`` dimensions.
``"both"``
    The two blocks concatenated, each divided by its root total variance over the training
    frames (so each block contributes the same expected squared distance), the appearance
    block then multiplied by ``appearance_weight``.

Default ``"landmarks"``: with key-shapes from 157 GRID s1 clips and NNLS fits of the other
39 (``python -m lipsync.bench keyshapes``, section ``features``) it had the lowest held-out
error, both in its own feature space (mean relative error 0.31, vs 0.41 appearance and 0.42
both) and for the mouth/jaw landmarks rebuilt from the weights (0.32, vs 0.84 and 0.37),
at K = 18 / 24 / 23.

Frames whose ``valid`` flag is false are not featurised: :meth:`FrameFeaturizer.transform`
returns NaN rows for them. A *valid* frame whose landmarks are not finite is corrupt input
(:class:`lipsync.errors.InputError` naming the frame).

Saved transform (``FrameFeaturizer.to_arrays`` / ``from_arrays``, stored inside the key-shapes
file with a ``transform_`` prefix): ``kind`` (str), ``n_components`` (int),
``appearance_weight`` (float), ``landmark_indices_`` (m,) int, ``scale_`` () float (inter-ocular
distance in canonical cm), ``pca_mean_`` (4608,) float, ``basis_`` (4608, n_components+1) float,
``block_scale_`` (2,) float (root total variance of the landmark and appearance blocks).
"""

import numpy as np

from lipsync.errors import InputError

KINDS = ("landmarks", "appearance", "both")
CROP_SHAPE = (48, 96)


def landmark_sets():
    """Mouth-and-jaw and outer-eye-corner landmark indices (from :mod:`lipsync.landmarks`).

    Returns
    -------
    mouth_and_jaw : (59,) int
        Lips (outer and inner loops) then jaw contour.
    eye_outer_corners : (2,) int
    """
    from lipsync import landmarks as lm

    return np.asarray(lm.MOUTH_AND_JAW, dtype=int), np.asarray(lm.EYE_OUTER_CORNERS, dtype=int)


def mouth_opening(canonical):
    """Inner-lip opening of each frame, canonical cm (:func:`lipsync.landmarks.mouth_opening`)."""
    from lipsync import landmarks as lm

    return lm.mouth_opening(np.asarray(canonical, dtype=float))


def valid_mask(frames):
    """The ``valid`` flags of a frame record, checked against its landmarks.

    Parameters
    ----------
    frames : mapping
        A frame record with ``valid`` (T,) and ``canonical`` (T, 478, 3).

    Returns
    -------
    (T,) bool
    """
    canonical = np.asarray(frames["canonical"])
    ok = np.asarray(frames["valid"], dtype=bool)
    if canonical.ndim != 3 or canonical.shape[1:] != (478, 3) or ok.shape != canonical.shape[:1]:
        raise InputError(f"frame record has canonical {canonical.shape} and valid {ok.shape}; "
                         "expected (T, 478, 3) and (T,)", "frames")
    return ok


class FrameFeaturizer:
    """Turn canonical landmarks and mouth crops into feature vectors.

    Parameters
    ----------
    kind : {"landmarks", "appearance", "both"}
    n_components : int
        PCA components of the mouth crops (appearance and both).
    appearance_weight : float
        Relative weight of the appearance block in ``"both"``.
    random_state : int
        Seed of the randomized PCA.

    Attributes
    ----------
    landmark_indices_ : (m,) int
    scale_ : float
        Median inter-ocular distance of the training frames (canonical cm).
    pca_mean_ : (4608,) float or None
    basis_ : (4608, n_components + 1) float or None
        Orthonormal basis of span(mean, components).
    block_scale_ : (2,) float
        Root total variance of the landmark and appearance blocks ("both"; else ones).
    n_features_ : int
    """

    def __init__(self, kind="landmarks", n_components=30, appearance_weight=1.0, random_state=0):
        self.kind = kind
        self.n_components = n_components
        self.appearance_weight = appearance_weight
        self.random_state = random_state

    def _check_params(self):
        if self.kind not in KINDS:
            raise InputError(f"features kind must be one of {KINDS}, got {self.kind!r}", "config")
        if self.kind != "landmarks" and not (isinstance(self.n_components, (int, np.integer))
                                             and self.n_components >= 1):
            raise InputError(f"n_components must be a positive integer, got {self.n_components!r}",
                             "config")
        if not (np.isfinite(self.appearance_weight) and self.appearance_weight > 0):
            raise InputError("appearance_weight must be a positive number", "config")

    def fit(self, canonical, mouth_crop=None):
        """Learn the normalisation (and PCA) from valid training frames.

        Parameters
        ----------
        canonical : (N, 478, 3) float
            Canonical landmarks of valid frames only.
        mouth_crop : (N, 48, 96) uint8, optional
            Needed for ``"appearance"`` and ``"both"``.

        Returns
        -------
        self
        """
        self._check_params()
        mouth_and_jaw, eyes = landmark_sets()
        canonical = np.asarray(canonical, dtype=float)
        self.landmark_indices_ = mouth_and_jaw
        iod = np.linalg.norm(canonical[:, eyes[0]] - canonical[:, eyes[1]], axis=-1)
        self.scale_ = float(np.median(iod))
        if not (np.isfinite(self.scale_) and self.scale_ > 0):
            raise InputError("inter-ocular distance of the training frames is zero or not finite",
                             "frames")
        self.pca_mean_ = None
        self.basis_ = None
        self.block_scale_ = np.ones(2)
        if self.kind != "landmarks":
            if mouth_crop is None:
                raise InputError(f"features kind {self.kind!r} needs mouth crops", "frames")
            from sklearn.decomposition import PCA

            pixels = _pixels(mouth_crop)
            n = min(self.n_components, pixels.shape[0] - 1, pixels.shape[1] - 1)
            if n < 1:
                raise InputError("too few frames for a PCA of the mouth crops", "frames")
            pca = PCA(n_components=n, svd_solver="randomized", random_state=self.random_state)
            pca.fit(pixels)
            self.pca_mean_ = pca.mean_
            # Orthonormal basis with the mean direction first, so coordinates stay uncentred.
            basis, _ = np.linalg.qr(np.column_stack([pca.mean_, pca.components_.T]))
            self.basis_ = basis
        if self.kind == "both":
            blocks = self._blocks(canonical, mouth_crop)
            self.block_scale_ = np.array([np.sqrt(b.var(axis=0).sum()) for b in blocks])
            self.block_scale_[self.block_scale_ <= 0] = 1.0
        self.n_features_ = self.transform_valid(canonical[:1], None if mouth_crop is None
                                                else np.asarray(mouth_crop)[:1]).shape[1]
        return self

    def _blocks(self, canonical, mouth_crop):
        blocks = []
        if self.kind in ("landmarks", "both"):
            lm = canonical[:, self.landmark_indices_, :] / self.scale_
            blocks.append(lm.reshape(len(lm), -1))
        if self.kind in ("appearance", "both"):
            blocks.append(_pixels(mouth_crop) @ self.basis_)
        return blocks

    def transform_valid(self, canonical, mouth_crop=None):
        """Features of frames that are all valid.

        Parameters
        ----------
        canonical : (N, 478, 3) float
        mouth_crop : (N, 48, 96) uint8, optional

        Returns
        -------
        (N, n_features) float
        """
        canonical = np.asarray(canonical, dtype=float)
        blocks = self._blocks(canonical, mouth_crop)
        if self.kind == "both":
            blocks = [blocks[0] / self.block_scale_[0],
                      blocks[1] * (self.appearance_weight / self.block_scale_[1])]
        return np.concatenate(blocks, axis=1)

    def transform(self, frames, clip="frames"):
        """Features of every frame of one clip; NaN rows for invalid frames.

        Parameters
        ----------
        frames : mapping
            Frame record with ``valid``, ``canonical`` and (for appearance) ``mouth_crop``.
        clip : str
            Named in error messages.

        Returns
        -------
        features : (T, n_features) float
        ok : (T,) bool
            Frames that got features.
        """
        ok = valid_mask(frames)
        canonical = np.asarray(frames["canonical"])
        out = np.full((len(canonical), self.n_features_), np.nan)
        if ok.any():
            crops = None if self.kind == "landmarks" else np.asarray(frames["mouth_crop"])[ok]
            out[ok] = self.transform_valid(canonical[ok], crops)
        bad = ok & ~np.isfinite(out).all(axis=1)
        if bad.any():
            raise InputError(f"valid frame {int(np.flatnonzero(bad)[0])} has non-finite "
                             "landmarks", clip)
        return out, ok

    def to_arrays(self, prefix="transform_"):
        """The fitted transform as a dict of numpy arrays (for an NPZ)."""
        empty = np.zeros((0,))
        return {
            prefix + "kind": np.asarray(self.kind),
            prefix + "n_components": np.asarray(self.n_components),
            prefix + "appearance_weight": np.asarray(float(self.appearance_weight)),
            prefix + "random_state": np.asarray(self.random_state),
            prefix + "landmark_indices_": self.landmark_indices_,
            prefix + "scale_": np.asarray(self.scale_),
            prefix + "pca_mean_": empty if self.pca_mean_ is None else self.pca_mean_,
            prefix + "basis_": np.zeros((0, 0)) if self.basis_ is None else self.basis_,
            prefix + "block_scale_": self.block_scale_,
            prefix + "n_features_": np.asarray(self.n_features_),
        }

    @classmethod
    def from_arrays(cls, arrays, prefix="transform_"):
        """Rebuild a fitted transform written by :meth:`to_arrays`."""
        self = cls(kind=str(arrays[prefix + "kind"]),
                   n_components=int(arrays[prefix + "n_components"]),
                   appearance_weight=float(arrays[prefix + "appearance_weight"]),
                   random_state=int(arrays[prefix + "random_state"]))
        self.landmark_indices_ = np.asarray(arrays[prefix + "landmark_indices_"], dtype=int)
        self.scale_ = float(arrays[prefix + "scale_"])
        mean = np.asarray(arrays[prefix + "pca_mean_"])
        basis = np.asarray(arrays[prefix + "basis_"])
        self.pca_mean_ = mean if mean.size else None
        self.basis_ = basis if basis.size else None
        self.block_scale_ = np.asarray(arrays[prefix + "block_scale_"], dtype=float)
        self.n_features_ = int(arrays[prefix + "n_features_"])
        return self


def _pixels(mouth_crop):
    crops = np.asarray(mouth_crop)
    if crops.ndim != 3 or crops.shape[1:] != CROP_SHAPE:
        raise InputError(f"mouth crops must be (T, {CROP_SHAPE[0]}, {CROP_SHAPE[1]}), "
                         f"got {crops.shape}", "frames")
    return crops.reshape(len(crops), -1).astype(float) / 255.0
