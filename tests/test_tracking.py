"""lipsync.tracking on real GRID frames (mediapipe runs for real, no mocks)."""

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from lipsync import landmarks as lm
from lipsync.errors import InputError
from lipsync.tracking import (
    FRAME_FIELDS,
    apply_similarity,
    interpolate_gaps,
    invert_similarity,
    load_frames,
    save_frames,
    short_gap_mask,
    track_frames,
    track_video,
    umeyama,
)
from lipsync.video import read_video

from test_video import write_video

CLIP = "bbaf2n"
W, H = 360, 288


@pytest.fixture(scope="module")
def clip(grid_dir):
    return grid_dir / "video" / f"{CLIP}.mpg"


@pytest.fixture(scope="module")
def tracked(clip):
    return track_video(clip)


@pytest.fixture(scope="module")
def frames(clip):
    return read_video(clip)[1]


def to_canonical(template, points):
    """Pose-free landmarks of one frame (478, 3) against a template, as track_video does."""
    pose = umeyama(template[lm.STABLE], points[None, lm.STABLE])
    return invert_similarity(points[None].astype(np.float64), *pose)[0]


def track_one(image):
    raw, found, _ = track_frames([np.ascontiguousarray(image)])
    assert found[0], "mediapipe lost the face"
    return raw[0].astype(np.float64)


# ------------------------------------------------------------------ fields


def test_fields_shapes_dtypes(tracked):
    d = tracked
    T = 75
    assert set(FRAME_FIELDS) == set(d)
    assert d["time"].shape == (T,) and d["time"].dtype == np.float64
    assert d["fps"] == 25.0
    assert_array_equal(d["image_size"], [W, H])
    assert d["landmarks"].shape == (T, 478, 3) and d["landmarks"].dtype == np.float32
    assert d["canonical"].shape == (T, 478, 3) and d["canonical"].dtype == np.float32
    assert d["tracked"].dtype == bool and d["valid"].dtype == bool
    assert d["pose_scale"].shape == (T,)
    assert d["pose_rotation"].shape == (T, 3, 3) and d["pose_translation"].shape == (T, 3)
    assert d["mouth_crop"].shape == (T, 48, 96) and d["mouth_crop"].dtype == np.uint8
    assert d["template"].shape == (478, 3)
    assert d["valid"].all() and d["n_invalid"] == 0 and d["n_interpolated"] == 0
    x, y = d["landmarks"][..., 0], d["landmarks"][..., 1]
    assert (x > 0).all() and (x < W).all() and (y > 0).all() and (y < H).all()
    # the face of a GRID speaker: outer eye corners ~60-90 px apart, mouth below the eyes
    eyes = d["landmarks"][:, lm.EYE_OUTER_CORNERS, :2]
    assert (40 < np.linalg.norm(eyes[:, 1] - eyes[:, 0], axis=1)).all()
    assert (d["landmarks"][:, lm.MOUTH_CORNERS, 1].mean(1) > eyes[:, :, 1].mean(1) + 20).all()


def test_pose_reconstructs_landmarks(tracked):
    d = tracked
    s, R, t = d["pose_scale"], d["pose_rotation"], d["pose_translation"]
    assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    assert_allclose(np.einsum("tji,tjk->tik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    back = apply_similarity(d["canonical"].astype(np.float64), s, R, t)
    assert_allclose(back, d["landmarks"], atol=2e-3)  # float32 storage
    # the similarity explains the skull points to well under a pixel
    fit = apply_similarity(np.broadcast_to(d["template"][lm.STABLE], (75, len(lm.STABLE), 3)).astype(float), s, R, t)
    rms = np.sqrt(((fit - d["landmarks"][:, lm.STABLE]) ** 2).sum(-1).mean())
    assert rms < 1.5, rms


def test_canonical_units_and_interocular(tracked):
    d = tracked
    assert_allclose(d["interocular"], 9.0, atol=0.1)  # the gauge fixes the template's to 9 cm
    mouth = np.linalg.norm(np.diff(d["canonical"][:, lm.MOUTH_CORNERS], axis=1)[:, 0], axis=-1)
    assert (4.0 < mouth).all() and (mouth < 6.5).all()  # an adult mouth, cm


def test_umeyama_recovers_similarity():
    rng = np.random.default_rng(7)
    src = rng.normal(size=(30, 3))
    q, _ = np.linalg.qr(rng.normal(size=(5, 3, 3)))
    R = q * np.sign(np.linalg.det(q))[:, None, None]
    s = rng.uniform(0.5, 3, 5)
    t = rng.normal(size=(5, 3)) * 10
    dst = apply_similarity(np.broadcast_to(src, (5, 30, 3)), s, R, t)
    s2, R2, t2 = umeyama(src, dst + rng.normal(scale=1e-9, size=dst.shape))
    assert_allclose(s2, s, rtol=1e-7)
    assert_allclose(R2, R, atol=1e-7)
    assert_allclose(t2, t, atol=1e-6)
    assert_allclose(invert_similarity(dst, s2, R2, t2), np.broadcast_to(src, dst.shape), atol=1e-6)


# ------------------------------------------------------------------ pose invariance


def test_shift_invariance(tracked, frames):
    """A frame and its copy shifted by (23, -11) px give the same canonical mouth.

    Tolerance: mean 0.15 cm, max 0.3 cm over the 40 lip points (mouth ~5 cm wide);
    that is mediapipe's own frame-to-frame jitter (a single-frame track of the same
    frame differs from the video-mode track by ~0.12 cm at most).
    """
    tpl = tracked["template"].astype(np.float64)
    k = 30
    a = track_one(frames[k])
    shifted = cv2.warpAffine(frames[k], np.float32([[1, 0, 23], [0, 1, -11]]), (W, H), borderMode=cv2.BORDER_REPLICATE)
    b = track_one(shifted)
    assert_allclose((b - a)[lm.LIPS, :2].mean(0), [23, -11], atol=1.5)  # the pixels did move
    err = np.linalg.norm(to_canonical(tpl, b) - to_canonical(tpl, a), axis=1)[lm.LIPS]
    assert err.mean() < 0.15 and err.max() < 0.3, (err.mean(), err.max())


def test_mirror_invariance(tracked, frames):
    """Mirror the image, track, mirror x back and swap left/right landmarks: same mouth.

    Tolerance: mean 0.2 cm, max 0.4 cm (the speaker's face is not exactly symmetric,
    and mediapipe sees a different face).
    """
    tpl = tracked["template"].astype(np.float64)
    perm = lm.symmetry_permutation(tpl)
    k = 30
    a = track_one(frames[k])
    m = track_one(frames[k][:, ::-1])
    m[:, 0] = W - m[:, 0]
    m = m[perm]
    err = np.linalg.norm(to_canonical(tpl, m) - to_canonical(tpl, a), axis=1)[lm.LIPS]
    assert err.mean() < 0.2 and err.max() < 0.4, (err.mean(), err.max())


def test_rotation_scale_invariance(tracked, frames):
    """An in-plane rotation by 12° and zoom by 0.9 moves pixels by ~17 px, canonical by < 0.3 cm."""
    tpl = tracked["template"].astype(np.float64)
    k = 30
    a = track_one(frames[k])
    M = cv2.getRotationMatrix2D((W / 2, H / 2), 12, 0.9)
    r = track_one(cv2.warpAffine(frames[k], M, (W, H), borderMode=cv2.BORDER_REPLICATE))
    assert np.linalg.norm(r - a, axis=1)[lm.LIPS].mean() > 10
    err = np.linalg.norm(to_canonical(tpl, r) - to_canonical(tpl, a), axis=1)[lm.LIPS]
    assert err.mean() < 0.15 and err.max() < 0.3, (err.mean(), err.max())


def test_canonical_steadier_than_pixels_on_closed_mouth(tracked):
    d = tracked
    closed = lm.mouth_opening(d["canonical"]) < 0.15
    assert closed.sum() >= 20
    canon_sd = d["canonical"][closed][:, lm.LIPS].std(0).mean()
    pixel_sd = (d["landmarks"][closed][:, lm.LIPS] / d["pose_scale"][closed, None, None]).std(0).mean()
    assert canon_sd < 0.5 * pixel_sd, (canon_sd, pixel_sd)


def test_clips_share_the_canonical_frame(grid_dir, tracked):
    """Two clips' templates agree on the skull points (the shared canonical frame)."""
    other = track_video(grid_dir / "video" / "bbal7s.mpg")
    diff = np.linalg.norm(other["template"] - tracked["template"], axis=1)
    assert diff[lm.STABLE].max() < 0.3, diff[lm.STABLE].max()
    assert np.median(diff[lm.LIPS]) < 0.3


def test_mouth_crop_is_a_mouth(tracked):
    crops = tracked["mouth_crop"].astype(float)
    assert crops.std(axis=(1, 2)).min() > 5  # texture, not a blank or a border
    # lips are darker than the skin around them: the middle rows are darker than the top rows
    assert (crops[:, 20:28].mean(axis=(1, 2)) < crops[:, :8].mean(axis=(1, 2))).mean() > 0.9
    # the crop follows the mouth: it changes with the opening
    opening = lm.mouth_opening(tracked["canonical"])
    assert np.corrcoef(opening, crops[:, 20:28, 30:66].mean(axis=(1, 2)))[0, 1] < -0.3


# ------------------------------------------------------------------ gaps


def test_short_gap_mask():
    tracked = np.array([0, 1, 1, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 1, 1, 0, 0], bool)
    expect = np.array([0, 0, 0, 1, 0, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0], bool)
    assert_array_equal(short_gap_mask(tracked, 3), expect)
    assert_array_equal(short_gap_mask(tracked, 4), expect | np.isin(np.arange(17), [9, 10, 11, 12]))
    assert not short_gap_mask(tracked, 0).any()
    assert not short_gap_mask(np.zeros(5, bool), 3).any()


def test_interpolate_gaps_is_linear():
    rng = np.random.default_rng(3)
    T = 40
    a, b = rng.normal(size=(2, 478, 3))
    truth = a + np.arange(T)[:, None, None] * b  # linear in time: interpolation is exact
    tracked = rng.random(T) > 0.3
    tracked[[0, -1]] = True
    tracked[20:25] = False  # one gap longer than max_gap
    filled, valid = interpolate_gaps(np.where(tracked[:, None, None], truth, 1e6), tracked, 3)
    assert_array_equal(valid, tracked | short_gap_mask(tracked, 3))
    assert not valid[20:25].any()
    assert_allclose(filled[valid], truth[valid], rtol=1e-12, atol=1e-9)
    assert np.isnan(filled[~valid]).all()


def test_gaps_in_a_real_video(frames, tmp_path):
    """Grey frames inside a real clip: a 2-frame gap is filled, an 8-frame gap counted."""
    grey = np.full_like(frames[0], 128)
    video = list(frames[:20]) + [grey] * 2 + list(frames[20:40]) + [grey] * 8 + list(frames[40:60])
    path = tmp_path / "gaps.mp4"
    write_video(path, video)
    d = track_video(path, max_invalid_share=0.5)
    assert_array_equal(np.nonzero(~d["tracked"])[0], [20, 21] + list(range(42, 50)))
    assert d["n_interpolated"] == 2 and d["n_invalid"] == 8
    assert np.isnan(d["canonical"][42:50]).all() and (d["mouth_crop"][42:50] == 0).all()
    assert np.isfinite(d["canonical"][20:22]).all() and (d["mouth_crop"][20:22] > 0).any()
    with pytest.raises(InputError, match=r"invalid in 8 of 70 frames \(11.4%") as err:
        track_video(path)  # default max_invalid_share 5 %
    assert str(path) in str(err.value)


# ------------------------------------------------------------------ errors and files


def test_no_face(tmp_path):
    rng = np.random.default_rng(0)
    noise = [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(5)]
    path = tmp_path / "noface.mp4"
    write_video(path, [np.full((H, W, 3), 128, np.uint8)] * 5 + noise)
    with pytest.raises(InputError, match="no face found") as err:
        track_video(path)
    assert str(path) in str(err.value)


def test_truncated_video(clip, tmp_path):
    cut = tmp_path / "cut.mpg"
    data = clip.read_bytes()
    cut.write_bytes(data[: int(0.3 * len(data))])
    with pytest.raises(InputError, match="truncated") as err:
        track_video(cut)
    assert str(cut) in str(err.value)


def test_missing_video(tmp_path):
    with pytest.raises(InputError, match="not found"):
        track_video(tmp_path / "missing.mpg")


def test_save_load_roundtrip(tracked, tmp_path):
    path = tmp_path / "frames" / f"{CLIP}.npz"
    save_frames(path, tracked)
    back = load_frames(path)
    assert set(back) == set(tracked)
    for k, v in tracked.items():
        assert_array_equal(back[k], v)
        assert np.asarray(back[k]).dtype == np.asarray(v).dtype
    assert list(path.parent.iterdir()) == [path]  # no temporary left behind
    some = load_frames(path, ("valid", "canonical", "crop_pixel_size"))
    assert set(some) == {"valid", "canonical", "crop_pixel_size"}
    assert_array_equal(some["canonical"], tracked["canonical"])
    assert np.ndim(some["crop_pixel_size"]) == 0


def test_load_missing_frames(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_frames(tmp_path / "x.npz")


def test_load_broken_frames(tmp_path):
    path = tmp_path / "x.npz"
    path.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a frame NPZ"):
        load_frames(path)


def test_load_incomplete_frames(tmp_path):
    path = tmp_path / "x.npz"
    np.savez(path, time=np.zeros(3))
    with pytest.raises(InputError, match="lacks fields"):
        load_frames(path)


def test_load_frames_lacking_a_requested_field(tmp_path):
    path = tmp_path / "x.npz"
    np.savez(path, time=np.zeros(3), valid=np.ones(3, bool))
    assert set(load_frames(path, ("time", "valid"))) == {"time", "valid"}
    with pytest.raises(InputError, match=r"x.npz: frame NPZ lacks fields \['canonical'\]"):
        load_frames(path, ("valid", "canonical"))
