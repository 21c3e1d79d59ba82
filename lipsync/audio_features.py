"""Frame-rate audio features of a line: log-mel energies, normalised per utterance.

The context model (:mod:`lipsync.models.context`) reads how the voice sounds around each
video frame: how loud it is and where its energy lies in frequency says how wide the jaw
opens and whether the lips are closed (silence inside a word), which the phone labels alone
do not say.

Features (:func:`log_mel`): the power spectrogram of 16 kHz mono audio (25 ms Hann windows
every 10 ms, :func:`librosa.stft`) through :func:`librosa.filters.mel`'s filter bank
(``n_mels`` triangular mel bands between 50 Hz and
7.6 kHz, Slaney-normalised), natural log (floored 80 dB below the line's loudest band energy, so that silence is
read the same at any level), plus one band-summed log energy. Each band is then **normalised per
utterance**, to zero mean and unit variance over the frames of the line that carry speech
(energy within 40 dB of the line's loudest frame, at least a tenth of the frames): a different recording level, microphone or
voice shifts and scales every band of a line alike, and that is removed, so a line recorded
quieter (or spoken by the TTS voice) is read like the training audio. The statistics come from
the speech frames only, so a line that is mostly silence is not normalised differently from
one that is mostly speech.

:func:`sample_at` reads the 10 ms feature rows at any frame times by linear interpolation
(times outside the audio hold the edge rows, which are silence in practice).

Audio at another sample rate is resampled to 16 kHz by :func:`lipsync.audio.resample`
before the analysis. All-silent or empty audio is refused: it has no speech to read.
"""

from functools import lru_cache

import numpy as np

from lipsync.errors import InputError

SR = 16000
HOP_S = 0.010
WIN_S = 0.025
N_MELS = 40
FMIN, FMAX = 50.0, 7600.0
# Frames quieter than this below the loudest frame of the line are not speech (dB).
SPEECH_RANGE_DB = 40.0
# Peak amplitude below which a line counts as silent (16-bit PCM rounds 1/32768 to zero).
SILENT_PEAK = 1e-4
# Power floor relative to the line's peak band power (-80 dB).
_RELATIVE_FLOOR = 1e-8
_N_FFT = 512


@lru_cache(maxsize=4)
def _mel_basis(n_mels):
    import librosa

    return librosa.filters.mel(sr=SR, n_fft=_N_FFT, n_mels=int(n_mels), fmin=FMIN, fmax=FMAX)


def log_mel(samples, sr=SR, n_mels=N_MELS, source=None):
    """Per-utterance normalised log-mel band energies and log energy every 10 ms.

    Parameters
    ----------
    samples : array_like, (n,) float
        Mono audio in [-1, 1].
    sr : int
        Sample rate of ``samples`` in Hz; other rates than 16 kHz are resampled.
    n_mels : int
        Mel bands.
    source : str, optional
        Line or file named in error messages.

    Returns
    -------
    ndarray, (F, n_mels + 1) float
        Row i describes the audio around i × 10 ms: the ``n_mels`` bands, then the
        band-summed log energy; each column has zero mean and unit variance over the
        line's speech frames.

    Raises
    ------
    InputError
        Samples that are not a finite 1-D array, a non-positive rate, audio shorter than one
        analysis window, or audio without any sound (peak below ``SILENT_PEAK``).
    """
    import librosa

    x = np.asarray(samples, dtype=np.float32)
    if x.ndim != 1 or not np.isfinite(x).all():
        raise InputError(f"audio must be a finite mono signal, got shape {x.shape}", source)
    if not float(sr) > 0:
        raise InputError(f"sample rate must be positive, got {sr}", source)
    if int(sr) != SR:
        from lipsync.audio import resample

        x = resample(x, int(sr), SR).astype(np.float32)
    if len(x) < int(WIN_S * SR):
        raise InputError(f"audio is {len(x) / SR:.3f} s long, shorter than one {WIN_S * 1e3:.0f} ms window", source)
    if np.abs(x).max() < SILENT_PEAK:
        raise InputError("audio is silent (no sample above -80 dB full scale): nothing to read the mouth from",
                         source)
    spectrum = librosa.stft(x, n_fft=_N_FFT, hop_length=int(HOP_S * SR), win_length=int(WIN_S * SR),
                            window="hann", center=True)
    power = (_mel_basis(n_mels) @ (spectrum.real**2 + spectrum.imag**2)).T.astype(float)
    floor = _RELATIVE_FLOOR * float(power.max())
    bands = np.log(power + floor)
    energy = np.log(power.sum(axis=1) + floor)
    feats = np.column_stack([bands, energy]).astype(float)
    speech = energy >= energy.max() - SPEECH_RANGE_DB * np.log(10.0) / 10.0
    if speech.sum() < max(2, len(speech) // 10):
        speech = energy >= np.quantile(energy, 0.9)
    mean = feats[speech].mean(axis=0)
    std = feats[speech].std(axis=0)
    return (feats - mean) / np.maximum(std, 1e-6)


def sample_at(features, times, hop_s=HOP_S):
    """Feature rows (one every ``hop_s`` seconds from 0) read at ``times`` (linear interpolation).

    Parameters
    ----------
    features : ndarray, (F, D)
    times : array_like, (T,) float
        Seconds; outside [0, (F - 1) hop_s] the edge rows are held.
    hop_s : float

    Returns
    -------
    ndarray, (T, D)
    """
    features = np.asarray(features, dtype=float)
    pos = np.clip(np.asarray(times, dtype=float) / float(hop_s), 0.0, len(features) - 1.0)
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, len(features) - 1)
    frac = (pos - lo)[:, None]
    return features[lo] * (1.0 - frac) + features[hi] * frac
