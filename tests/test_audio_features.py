"""lipsync.audio_features on real GRID audio: layout, per-utterance normalisation, errors."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lipsync.audio_features import HOP_S, N_MELS, SR, log_mel, sample_at
from lipsync.errors import InputError


@pytest.fixture(scope="module")
def grid_audio(grid_dir):
    from lipsync.alignment import read_grid_align
    from lipsync.audio import load_audio

    clip = "bbaf2n"
    return load_audio(grid_dir / "video" / f"{clip}.mpg"), read_grid_align(grid_dir / "align" / f"{clip}.align")


def test_log_mel_layout_on_real_audio(grid_audio):
    samples, _ = grid_audio
    F = log_mel(samples)
    assert F.shape == (len(samples) // int(HOP_S * SR) + 1, N_MELS + 1) and np.isfinite(F).all()


def test_log_mel_energy_is_higher_in_words_than_in_silence(grid_audio):
    samples, words = grid_audio
    energy = log_mel(samples)[:, -1]
    t = np.arange(len(energy)) * HOP_S
    inside = np.zeros(len(t), bool)
    for start, end, word in words:
        if word not in ("sil", "sp"):
            inside |= (t >= start) & (t < end)
    assert energy[inside].mean() > energy[~inside].mean() + 1.0


def test_log_mel_ignores_the_recording_level(grid_audio):
    samples, _ = grid_audio
    assert_allclose(log_mel(0.1 * samples), log_mel(samples), atol=1e-3)


def test_log_mel_normalises_over_speech_frames(grid_audio):
    samples, _ = grid_audio
    # more silence around the line changes neither the speech frames' statistics nor their features
    padded = np.concatenate([np.zeros(SR * 3, np.float32) + 1e-5, samples, np.zeros(SR * 3, np.float32) + 1e-5])
    a, b = log_mel(samples), log_mel(padded)
    mid = slice(300 + 5, 300 + len(a) - 5)
    assert np.corrcoef(a[5:-5, -1], b[mid, -1])[0, 1] > 0.99
    assert abs(a[5:-5, -1].mean() - b[mid, -1].mean()) < 0.2


def test_log_mel_resamples_other_rates(grid_audio):
    from lipsync.audio import resample

    samples, _ = grid_audio
    a = log_mel(samples)
    b = log_mel(resample(samples, SR, 44100), sr=44100)
    n = min(len(a), len(b))
    assert np.corrcoef(a[:n, -1], b[:n, -1])[0, 1] > 0.99


def test_sample_at_interpolates_and_holds_the_edges():
    F = np.arange(10, dtype=float)[:, None] * [1.0, 2.0]
    assert_allclose(sample_at(F, [0.0, 0.015, 0.09, 1.0, -1.0]), [[0, 0], [1.5, 3], [9, 18], [9, 18], [0, 0]])


@pytest.mark.parametrize("samples, message", [
    (np.zeros(16000, np.float32), "silent"),
    (np.zeros(100, np.float32), "shorter than one 25 ms window"),
    (np.full((2, 100), 0.1, np.float32), "finite mono signal"),
    (np.array([0.1, np.nan] * 8000, np.float32), "finite mono signal"),
])
def test_log_mel_errors(samples, message):
    with pytest.raises(InputError, match=message) as err:
        log_mel(samples, source="line_7")
    assert "line_7" in str(err.value)
