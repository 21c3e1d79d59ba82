"""lipsync.video on real GRID clips and on broken files made in a tmp dir."""

import av
import numpy as np
import pytest
from numpy.testing import assert_allclose

from lipsync.errors import InputError
from lipsync.video import iter_frames, probe, read_video

CLIP = "bbaf2n"


@pytest.fixture(scope="module")
def clip(grid_dir):
    return grid_dir / "video" / f"{CLIP}.mpg"


def write_video(path, frames, fps=25, faststart=False):
    """Encode RGB frames (T, H, W, 3) uint8 with MPEG-4 Part 2 into ``path``."""
    options = {"movflags": "faststart"} if faststart else {}
    with av.open(str(path), "w", options=options) as container:
        stream = container.add_stream("mpeg4", rate=fps)
        stream.width, stream.height = frames[0].shape[1], frames[0].shape[0]
        stream.pix_fmt = "yuv420p"
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def test_read_grid_clip(clip):
    times, frames, info = read_video(clip)
    assert info.fps == 25.0 and (info.width, info.height) == (360, 288)
    assert frames.shape == (75, 288, 360, 3) and frames.dtype == np.uint8
    assert times.dtype == np.float64
    assert_allclose(times, np.arange(75) / 25.0, atol=1e-9)
    assert abs(info.n_frames - 75) <= 1
    assert 60 < frames.mean() < 200  # a real picture, not a blank


def test_iter_frames_matches_read_video(clip):
    times, frames, _ = read_video(clip)
    for i, (t, frame) in enumerate(iter_frames(clip)):
        assert t == times[i]
        np.testing.assert_array_equal(frame, frames[i])
    assert i == 74


def test_truncated_mpeg_program_stream(clip, tmp_path):
    data = clip.read_bytes()
    cut = tmp_path / "cut.mpg"
    cut.write_bytes(data[: int(0.3 * len(data))])
    with pytest.raises(InputError, match="truncated") as err:
        read_video(cut)
    assert str(cut) in str(err.value)


def test_missing_file(tmp_path):
    missing = tmp_path / "nope.mpg"
    with pytest.raises(InputError, match="not found") as err:
        read_video(missing)
    assert str(missing) in str(err.value)


def test_unreadable_file(tmp_path):
    junk = tmp_path / "junk.mpg"
    junk.write_bytes(np.random.default_rng(0).integers(0, 256, 20000, dtype=np.uint8).tobytes())
    with pytest.raises(InputError, match="cannot open|no video|no video frame") as err:
        read_video(junk)
    assert str(junk) in str(err.value)


def test_no_video_stream(tmp_path):
    import soundfile

    wav = tmp_path / "speech.wav"
    soundfile.write(wav, np.zeros(16000, dtype=np.float32), 16000)
    with pytest.raises(InputError, match="no video stream") as err:
        probe(wav)
    assert str(wav) in str(err.value)


def test_frame_shortfall_against_header(clip, tmp_path):
    # An MP4 with its index first announces all 75 frames; cut it in half.
    _, frames, _ = read_video(clip)
    full = tmp_path / "full.mp4"
    write_video(full, frames, faststart=True)
    assert probe(full).n_frames == 75
    data = full.read_bytes()
    half = tmp_path / "half.mp4"
    half.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="decoded only 25 of the 75") as err:
        read_video(half)
    assert str(half) in str(err.value)


def test_no_decodable_frame(clip, tmp_path):
    _, frames, _ = read_video(clip)
    full = tmp_path / "full.mp4"
    write_video(full, frames[:10], faststart=True)
    data = full.read_bytes()
    mdat = data.find(b"mdat")
    stub = tmp_path / "stub.mp4"
    stub.write_bytes(data[: mdat + 4])  # index and nothing of the picture data
    with pytest.raises(InputError, match="no video frame") as err:
        read_video(stub)
    assert str(stub) in str(err.value)


def test_corrupt_picture_data(clip, tmp_path):
    _, frames, _ = read_video(clip)
    full = tmp_path / "full.mp4"
    write_video(full, frames, faststart=True)
    data = bytearray(full.read_bytes())
    mdat = data.find(b"mdat")
    a = mdat + 8 + (len(data) - mdat) // 3
    data[a : a + (len(data) - mdat) // 3] = bytes((len(data) - mdat) // 3)  # zero a third of the pictures
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(bytes(data))
    with pytest.raises(InputError, match="decoding failed after") as err:
        read_video(broken)
    assert str(broken) in str(err.value)
