"""lipsync.audio: reading audio files and video soundtracks, writing WAV."""

import numpy as np
import pytest
import soundfile as sf
from numpy.testing import assert_allclose

from lipsync.audio import duration, extract_audio, load_audio, resample, write_wav
from lipsync.errors import InputError

CLIP = "bbaf2n"


def _tone(sr, seconds=1.0, freq=440.0, channels=2):
    t = np.arange(int(sr * seconds)) / sr
    mono = 0.5 * np.sin(2 * np.pi * freq * t)
    return np.stack([mono] * channels, axis=1).astype(np.float32)


def _peak_hz(x, sr):
    spectrum = np.abs(np.fft.rfft(x * np.hanning(len(x))))
    return np.argmax(spectrum) * sr / len(x)


def _video_only(path, n_frames=5):
    import av

    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=25)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        for i in range(n_frames):
            img = np.full((48, 64, 3), 20 * i, np.uint8)
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def test_grid_video_soundtrack(grid_dir):
    video = grid_dir / "video" / f"{CLIP}.mpg"
    x = load_audio(video)
    assert x.dtype == np.float32 and x.ndim == 1
    # MP2 44.1 kHz stereo, 3 s clip, resampled to 16 kHz mono
    assert abs(x.shape[0] / 16000 - 2.978) < 0.01
    assert_allclose(duration(video), x.shape[0] / 16000, atol=1e-3)
    assert 0.01 < np.sqrt(np.mean(x**2)) < 0.5
    assert np.abs(x).max() < 1.1


@pytest.mark.parametrize("fmt", ["WAV", "FLAC", "OGG", "MP3"])
def test_audio_formats_resampled_to_mono(tmp_path, fmt):
    path = tmp_path / f"tone.{fmt.lower()}"
    sf.write(str(path), _tone(44100), 44100, format=fmt)
    x = load_audio(path, sr=16000)
    assert x.dtype == np.float32 and x.ndim == 1
    # MP3 adds encoder delay and padding
    assert abs(x.shape[0] - 16000) <= (1200 if fmt == "MP3" else 1)
    assert abs(_peak_hz(x, 16000) - 440.0) < 2.0
    mid = x[2000:14000]
    assert_allclose(np.sqrt(np.mean(mid**2)), 0.5 / np.sqrt(2), rtol=0.05)


def test_channels_are_averaged(tmp_path):
    stereo = _tone(16000)
    stereo[:, 1] = 0.0
    path = tmp_path / "left.wav"
    sf.write(str(path), stereo, 16000, subtype="FLOAT")
    assert_allclose(load_audio(path), stereo[:, 0] / 2, atol=1e-6)


def test_resample_keeps_amplitude_and_length():
    x = _tone(48000, channels=1)[:, 0]
    y = resample(x, 48000, 16000)
    assert y.shape == (16000,)
    assert_allclose(np.sqrt(np.mean(y[1000:-1000] ** 2)), 0.5 / np.sqrt(2), rtol=1e-3)
    assert resample(x, 16000, 16000) is not None and resample(x, 16000, 16000).shape == x.shape


def test_extract_audio_writes_16bit_mono_wav(grid_dir, tmp_path):
    out = tmp_path / "sub" / f"{CLIP}.wav"
    seconds = extract_audio(grid_dir / "video" / f"{CLIP}.mpg", out)
    info = sf.info(str(out))
    assert (info.samplerate, info.channels, info.subtype) == (16000, 1, "PCM_16")
    assert_allclose(info.duration, seconds)
    expected = np.clip(load_audio(grid_dir / "video" / f"{CLIP}.mpg"), -1, 1)  # PCM range
    assert_allclose(load_audio(out), expected, atol=1e-4)
    assert sorted(p.name for p in out.parent.iterdir()) == [out.name]


def test_write_wav_roundtrip(tmp_path):
    rng = np.random.default_rng(0)
    x = rng.uniform(-0.9, 0.9, 8000).astype(np.float32)
    write_wav(tmp_path / "n.wav", x, 8000)
    assert_allclose(load_audio(tmp_path / "n.wav", sr=8000), x, atol=1 / 32767)
    assert_allclose(duration(tmp_path / "n.wav"), 1.0)
    with pytest.raises(ValueError):
        write_wav(tmp_path / "s.wav", np.zeros((10, 2)), 8000)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="no such file") as err:
        load_audio(tmp_path / "nope.wav")
    assert "nope.wav" in str(err.value)


def test_corrupt_audio(tmp_path):
    bad = tmp_path / "corrupt.wav"
    bad.write_bytes(b"RIFF" + np.random.default_rng(1).bytes(400))
    with pytest.raises(InputError, match="cannot read audio") as err:
        load_audio(bad)
    assert "corrupt.wav" in str(err.value)
    with pytest.raises(InputError):
        extract_audio(bad, tmp_path / "out.wav")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["corrupt.wav"]


def test_video_without_audio_track(tmp_path):
    video = tmp_path / "silent.mp4"
    _video_only(video)
    with pytest.raises(InputError, match="no audio track") as err:
        load_audio(video)
    assert "silent.mp4" in str(err.value)
    with pytest.raises(InputError, match="no audio track"):
        extract_audio(video, tmp_path / "silent.wav")
    assert not (tmp_path / "silent.wav").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["silent.mp4"]
