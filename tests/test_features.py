"""Frame features: landmark normalisation, uncentred PCA of the crops, block weighting."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from lipsync import landmarks as lm
from lipsync.errors import InputError
from lipsync.features import FrameFeaturizer


def record(seed=0, T=40):
    rng = np.random.default_rng(seed)
    face = rng.normal(scale=3.0, size=(478, 3))
    face[lm.EYE_OUTER_CORNERS[0]] = (-4.5, -3.0, 0.0)
    face[lm.EYE_OUTER_CORNERS[1]] = (4.5, -3.0, 0.0)
    canonical = np.repeat(face[None], T, axis=0)
    canonical[:, lm.MOUTH_AND_JAW] += rng.normal(scale=0.2, size=(T, len(lm.MOUTH_AND_JAW), 3))
    return {
        "time": np.arange(T) / 25.0,
        "valid": np.ones(T, bool),
        "canonical": canonical.astype(np.float32),
        "mouth_crop": rng.integers(0, 256, size=(T, 48, 96), dtype=np.uint8),
    }


def test_landmark_features_are_mouth_and_jaw_over_interocular():
    rec = record()
    fz = FrameFeaturizer("landmarks").fit(rec["canonical"])
    F, ok = fz.transform(rec)
    assert F.shape == (40, 3 * len(lm.MOUTH_AND_JAW)) and ok.all()
    assert_allclose(fz.scale_, 9.0, rtol=1e-6)
    expected = rec["canonical"][:, lm.MOUTH_AND_JAW].reshape(40, -1) / 9.0
    assert_allclose(F, expected, rtol=1e-6)


def test_landmark_features_scale_invariant():
    rec = record(1)
    big = dict(rec, canonical=rec["canonical"] * 2.5)
    F1, _ = FrameFeaturizer("landmarks").fit(rec["canonical"]).transform(rec)
    F2, _ = FrameFeaturizer("landmarks").fit(big["canonical"]).transform(big)
    assert_allclose(F2, F1, rtol=1e-5)


def test_appearance_keeps_pixel_distances_in_span():
    # With as many components as frames - 1 the subspace holds every training crop, so
    # feature distances and blends are exactly pixel distances and pixel blends.
    rec = record(2, T=12)
    fz = FrameFeaturizer("appearance", n_components=11).fit(rec["canonical"], rec["mouth_crop"])
    F, _ = fz.transform(rec)
    assert F.shape == (12, 12)
    P = rec["mouth_crop"].reshape(12, -1) / 255.0
    dF = np.linalg.norm(F[:, None] - F[None], axis=2)
    dP = np.linalg.norm(P[:, None] - P[None], axis=2)
    assert_allclose(dF, dP, atol=1e-9)
    assert_allclose(np.linalg.norm(F, axis=1), np.linalg.norm(P, axis=1), rtol=1e-9)


def test_appearance_is_a_contraction():
    rec = record(3, T=30)
    fz = FrameFeaturizer("appearance", n_components=5).fit(rec["canonical"], rec["mouth_crop"])
    F, _ = fz.transform(rec)
    assert F.shape == (30, 6)
    P = rec["mouth_crop"].reshape(30, -1) / 255.0
    dF = np.linalg.norm(F[:, None] - F[None], axis=2)
    dP = np.linalg.norm(P[:, None] - P[None], axis=2)
    assert (dF <= dP + 1e-9).all()


@pytest.mark.parametrize("weight", [1.0, 2.0])
def test_both_blocks_have_documented_weights(weight):
    rec = record(4)
    fz = FrameFeaturizer("both", n_components=6, appearance_weight=weight)
    fz.fit(rec["canonical"], rec["mouth_crop"])
    F, _ = fz.transform(rec)
    m = 3 * len(lm.MOUTH_AND_JAW)
    assert F.shape == (40, m + 7)
    assert_allclose(F[:, :m].var(axis=0).sum(), 1.0, rtol=1e-6)
    assert_allclose(F[:, m:].var(axis=0).sum(), weight**2, rtol=1e-6)


def test_invalid_frames_get_nan_rows():
    rec = record(5)
    rec["valid"][[3, 9]] = False
    rec["canonical"][[3, 9]] = np.nan
    fz = FrameFeaturizer("both", n_components=4).fit(rec["canonical"][rec["valid"]],
                                                     rec["mouth_crop"][rec["valid"]])
    F, ok = fz.transform(rec)
    assert_array_equal(ok, rec["valid"])
    assert np.isnan(F[[3, 9]]).all() and np.isfinite(F[ok]).all()


def test_roundtrip_arrays():
    rec = record(6)
    fz = FrameFeaturizer("both", n_components=5).fit(rec["canonical"], rec["mouth_crop"])
    back = FrameFeaturizer.from_arrays(fz.to_arrays())
    assert_allclose(back.transform(rec)[0], fz.transform(rec)[0])


def test_error_valid_frame_not_finite():
    rec = record(7)
    fz = FrameFeaturizer("landmarks").fit(rec["canonical"])
    rec["canonical"][5, lm.JAW[0], 0] = np.inf
    with pytest.raises(InputError, match="s1_abc.*valid frame 5 has non-finite"):
        fz.transform(rec, clip="s1_abc")


def test_error_bad_settings_and_shapes():
    rec = record(8)
    with pytest.raises(InputError, match="features kind"):
        FrameFeaturizer("pixels").fit(rec["canonical"])
    with pytest.raises(InputError, match="n_components"):
        FrameFeaturizer("appearance", n_components=0).fit(rec["canonical"], rec["mouth_crop"])
    with pytest.raises(InputError, match="needs mouth crops"):
        FrameFeaturizer("appearance").fit(rec["canonical"])
    with pytest.raises(InputError, match="mouth crops must be"):
        FrameFeaturizer("appearance").fit(rec["canonical"], rec["mouth_crop"][:, :40])
    fz = FrameFeaturizer("landmarks").fit(rec["canonical"])
    with pytest.raises(InputError, match="expected"):
        fz.transform(dict(rec, canonical=rec["canonical"][:, :468]))
