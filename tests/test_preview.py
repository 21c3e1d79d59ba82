"""Preview MP4s: streams, sync, content, side-by-side, rendered animation, errors."""

from fractions import Fraction

import av
import numpy as np
import pytest
import soundfile
from numpy.testing import assert_array_equal

from lipsync.errors import InputError
from lipsync.preview import frames_at_rate, make_preview, video_frames, write_preview
from lipsync.render import MeshRenderer

FPS = 25


def _frames(n, height=64, width=96):
    """Moving bright square on a gradient: every frame differs, none is blank."""
    y, x = np.mgrid[:height, :width]
    base = np.stack([x * 255 // width, y * 255 // height, np.full_like(x, 90)], -1)
    frames = []
    for t in range(n):
        frame = base.astype(np.uint8)
        left = (4 * t) % (width - 16)
        frame[20:36, left:left + 16] = 250
        frames.append(frame)
    return frames


@pytest.fixture
def wav(tmp_path):
    path = tmp_path / "line.wav"
    rate = 16000
    t = np.arange(2 * rate) / rate  # 2 s = 50 frames
    soundfile.write(path, 0.3 * np.sin(2 * np.pi * 440 * t), rate)
    return path


def _probe(path):
    with av.open(str(path)) as container:
        streams = {s.type: s for s in container.streams}
        info = {kind: dict(codec=s.codec_context.name,
                           duration=float(s.duration * s.time_base), start=s.start_time)
                for kind, s in streams.items()}
        info["video"]["size"] = (streams["video"].height, streams["video"].width)
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    samples = 0
    if "audio" in info:
        with av.open(str(path)) as container:
            samples = sum(f.samples for f in container.decode(audio=0))
            info["audio"]["rate"] = container.streams.audio[0].rate
    return info, frames, samples


def test_streams_and_sync(tmp_path, wav):
    frames = _frames(50)
    path = write_preview(tmp_path / "p.mp4", iter(frames), FPS, wav)
    info, decoded, samples = _probe(path)
    assert info["video"]["codec"] == "h264" and info["audio"]["codec"] == "aac"
    assert info["video"]["start"] == 0 and info["audio"]["start"] == 0
    assert abs(info["video"]["duration"] - 2.0) < 1e-6
    assert abs(info["video"]["duration"] - info["audio"]["duration"]) <= 1 / FPS
    assert info["audio"]["rate"] == 48000
    assert 0 <= samples - 2 * 48000 <= 1024  # AAC pads its last 1024-sample frame
    assert len(decoded) == 50
    # frames come out in order and close to what went in (lossy, so a tolerance)
    for t in (0, 17, 49):
        error = np.abs(decoded[t].astype(int) - frames[t].astype(int)).mean()
        assert error < 6, (t, error)
        assert np.abs(decoded[t].astype(int) - frames[t + 1 if t < 49 else 0]).mean() > error


def test_audio_samples_survive(tmp_path, wav):
    path = write_preview(tmp_path / "p.mp4", _frames(50), FPS, wav)
    with av.open(str(path)) as container:
        sound = np.concatenate([f.to_ndarray().ravel() for f in container.decode(audio=0)])
    # a 440 Hz tone at amplitude 0.3: check its level and pitch
    assert abs(np.sqrt(np.mean(sound[2000:-2000] ** 2)) - 0.3 / np.sqrt(2)) < 0.02
    spectrum = np.abs(np.fft.rfft(sound[:48000]))  # 1 s: 1 Hz bins
    assert abs(np.argmax(spectrum) - 440) <= 1


def test_odd_size_without_audio(tmp_path):
    path = write_preview(tmp_path / "p.mp4", _frames(5, 33, 47), 30)
    info, decoded, _ = _probe(path)
    assert "audio" not in info
    assert info["video"]["size"] == (34, 48) and len(decoded) == 5


def test_side_by_side(tmp_path):
    renders = _frames(10, 64, 96)
    real = [np.full((128, 160, 3), 25 * t, np.uint8) for t in range(10)]
    path = write_preview(tmp_path / "p.mp4", renders, FPS, side_by_side=real)
    info, decoded, _ = _probe(path)
    assert info["video"]["size"] == (64, 80 + 96)
    for t in (0, 5, 9):
        assert abs(decoded[t][:, :80].astype(int).mean() - 25 * t) < 4
        assert np.abs(decoded[t][:, 80:].astype(int) - renders[t]).mean() < 6


def test_side_by_side_one_short_holds_last(tmp_path):
    real = [np.full((64, 64, 3), 200, np.uint8)] * 9
    path = write_preview(tmp_path / "p.mp4", _frames(10), FPS, side_by_side=real)
    _, decoded, _ = _probe(path)
    assert len(decoded) == 10 and abs(decoded[9][:, :64].mean() - 200) < 4


def test_make_preview_of_rendered_cube(tmp_path, wav):
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4],
                      [1, 5, 7, 3]])
    angle = np.linspace(0, np.pi / 2, 50)
    rotation = np.stack([np.stack([np.cos(angle), np.zeros(50), np.sin(angle)], -1),
                         np.tile([0.0, 1, 0], (50, 1)),
                         np.stack([-np.sin(angle), np.zeros(50), np.cos(angle)], -1)], 1)
    points = np.einsum("tij,nj->tni", rotation, corners - 0.5)
    with MeshRenderer(quads, 96, 96, view="three_quarter") as renderer:
        path = make_preview(tmp_path / "cube.mp4", renderer, points, FPS, wav)
        expected = renderer.render(points[25])
    info, decoded, _ = _probe(path)
    assert abs(info["video"]["duration"] - info["audio"]["duration"]) <= 1 / FPS
    assert len(decoded) == 50
    # contact sheet: every sampled frame shows a shaded object, and they differ
    background = np.round(np.array(renderer.background) * 255)
    sheet = [decoded[t] for t in range(0, 50, 10)]
    for frame in sheet:
        mask = np.abs(frame.astype(float) - background).max(axis=2) > 12
        assert 0.05 < mask.mean() < 0.9
        assert frame[mask].astype(float).std() > 5
    assert np.abs(sheet[0].astype(int) - sheet[-1]).mean() > 1
    assert np.abs(decoded[25].astype(int) - expected).mean() < 4


def test_video_frames_round_trip(tmp_path):
    frames = _frames(6)
    path = write_preview(tmp_path / "p.mp4", frames, FPS)
    back = list(video_frames(path))
    assert len(back) == 6 and back[0].shape == (64, 96, 3)


def _flat_frames(n):
    """Frame k is a flat grey of level 10 k + 20: its index survives encoding."""
    return [np.full((32, 48, 3), 10 * k + 20, np.uint8) for k in range(n)]


def _index(frame):
    return int(round((frame.astype(float).mean() - 20) / 10))


def test_frames_at_rate_picks_the_frame_nearest_in_time(tmp_path):
    video = write_preview(tmp_path / "real.mp4", _flat_frames(20), 25)  # 0.8 s
    shown = list(frames_at_rate(video, 30, 24))  # 0.8 s at 30 fps
    assert len(shown) == 24
    assert [_index(f) for f in shown] == [round(t * 25 / 30 + 1e-9) for t in range(24)]


def test_frames_at_rate_slower_output(tmp_path):
    video = write_preview(tmp_path / "real.mp4", _flat_frames(20), 25)
    assert [_index(f) for f in frames_at_rate(video, 7, 6)] == [0, 4, 7, 11, 14, 18]


def test_frames_at_rate_stops_where_the_video_ends(tmp_path):
    video = write_preview(tmp_path / "real.mp4", _flat_frames(10), 25)  # 0.4 s
    shown = list(frames_at_rate(video, 25, 40))
    # the last frame shows for its own period and one more: a one-frame shortfall is held
    assert [_index(f) for f in shown] == list(range(10)) + [9]
    with pytest.raises(InputError, match="side_by_side ran out of frames"):
        write_preview(tmp_path / "p.mp4", _frames(40), 25, side_by_side=frames_at_rate(video, 25, 40))


def test_frames_at_rate_unreadable_video(tmp_path):
    bad = tmp_path / "real.mp4"
    bad.write_bytes(b"not a video")
    with pytest.raises(InputError, match="real.mp4"):
        list(frames_at_rate(bad, 30, 10))


def test_fractional_fps(tmp_path):
    path = write_preview(tmp_path / "p.mp4", _frames(30), 30000 / 1001)
    with av.open(str(path)) as container:
        assert container.streams.video[0].average_rate == Fraction(30000, 1001)


# ----------------------------------------------------------------------------- errors


def test_error_audio_unreadable(tmp_path):
    bad = tmp_path / "bad.wav"
    bad.write_bytes(b"\x00not audio" * 50)
    with pytest.raises(InputError, match="unreadable|no audio") as err:
        write_preview(tmp_path / "p.mp4", _frames(3), FPS, bad)
    assert err.value.path == str(bad)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.wav"]


def test_error_no_frames(tmp_path):
    with pytest.raises(InputError, match="no frames"):
        write_preview(tmp_path / "p.mp4", [], FPS)
    assert list(tmp_path.iterdir()) == []


def test_error_frame_size_changes_midway(tmp_path):
    frames = _frames(4) + _frames(1, 32, 32)
    with pytest.raises(InputError, match="frame 4"):
        write_preview(tmp_path / "p.mp4", frames, FPS)
    assert list(tmp_path.iterdir()) == []


def test_error_frame_dtype(tmp_path):
    with pytest.raises(InputError, match="uint8"):
        write_preview(tmp_path / "p.mp4", [np.zeros((8, 8, 3))], FPS)


def test_error_side_by_side_count(tmp_path):
    real = [np.zeros((64, 64, 3), np.uint8)] * 5
    with pytest.raises(InputError, match="ran out of frames at frame 6"):
        write_preview(tmp_path / "p.mp4", _frames(10), FPS, side_by_side=real)
    with pytest.raises(InputError, match="has 15 frames for 10"):
        write_preview(tmp_path / "p.mp4", _frames(10), FPS, side_by_side=real * 3)
    assert list(tmp_path.iterdir()) == []


def test_error_bad_fps(tmp_path):
    with pytest.raises(InputError, match="fps"):
        write_preview(tmp_path / "p.mp4", _frames(2), 0)
    assert list(tmp_path.iterdir()) == []


def test_error_not_mp4(tmp_path):
    with pytest.raises(InputError, match=r"\.mp4"):
        write_preview(tmp_path / "p.avi", _frames(2), FPS)


def test_error_nan_points(tmp_path):
    corners = np.zeros((2, 8, 3))
    corners[1, 3, 0] = np.nan
    with MeshRenderer(np.array([[0, 1, 2]]), 16, 16) as renderer:
        with pytest.raises(InputError, match="NaN"):
            make_preview(tmp_path / "p.mp4", renderer, corners, FPS)
    assert_array_equal(list(tmp_path.iterdir()), [])
