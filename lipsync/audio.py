"""Reading speech audio from audio files and video containers.

Everything downstream works on **mono float32 samples in [-1, 1] at 16 kHz** (the rate of
the pocketsphinx en-us model). :func:`load_audio` reads

- audio files through soundfile / libsndfile (WAV, FLAC, OGG/Vorbis, MP3, AIFF, ...), and
- the audio track of video containers through PyAV / ffmpeg (``.mpg`` with MP2 as in GRID,
  ``.mp4`` with AAC, ``.mov``, ``.mkv``, ...),

averages the channels and resamples with a polyphase filter
(:func:`scipy.signal.resample_poly`). :func:`extract_audio` / :func:`write_wav` write
16-bit PCM mono WAV files, atomically.
"""

import math
from pathlib import Path

import numpy as np

from lipsync.atomic import atomic_path
from lipsync.errors import InputError

DEFAULT_SR = 16000


def _check_exists(path):
    path = Path(path)
    if not path.exists():
        raise InputError("no such file", path)
    if not path.is_file():
        raise InputError("not a file", path)
    return path


def _read_soundfile(path):
    """(samples (n, channels) float32, rate), or None if libsndfile cannot read ``path``."""
    import soundfile as sf

    try:
        data, rate = sf.read(str(path), dtype="float32", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, TypeError, ValueError):
        return None
    return data, rate


def _read_pyav(path):
    """(samples (n, channels) float32, rate) of the first audio track, via PyAV."""
    import av

    try:
        container = av.open(str(path))
    except (av.FFmpegError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read audio: not a readable audio or video file ({exc})", path)
    with container:
        if not container.streams.audio:
            kinds = ", ".join(s.type for s in container.streams) or "none"
            raise InputError(f"video has no audio track (streams: {kinds})", path)
        stream = container.streams.audio[0]
        # Planar float keeps the channels apart; the channel average is done here so the
        # result does not depend on ffmpeg's downmix gains.
        resampler = None
        chunks = []
        rate = None
        try:
            for frame in container.decode(stream):
                if resampler is None:
                    rate = frame.sample_rate
                    resampler = av.AudioResampler(format="fltp", layout=frame.layout, rate=rate)
                for out in resampler.resample(frame):
                    chunks.append(out.to_ndarray())
            if resampler is not None:
                for out in resampler.resample(None):
                    chunks.append(out.to_ndarray())
        except (av.FFmpegError, ValueError) as exc:
            raise InputError(f"cannot decode the audio track ({exc})", path)
    if not chunks:
        raise InputError("the audio track contains no samples", path)
    data = np.concatenate(chunks, axis=1).T.astype(np.float32, copy=False)
    return data, rate


def resample(samples, sr_in, sr_out):
    """Resample a 1-D signal with a polyphase filter.

    Parameters
    ----------
    samples : numpy.ndarray, shape (n,)
    sr_in, sr_out : int
        Input and output sampling rates in Hz.

    Returns
    -------
    numpy.ndarray, shape (round(n * sr_out / sr_in),), float32
    """
    from scipy.signal import resample_poly

    sr_in, sr_out = int(sr_in), int(sr_out)
    if sr_in == sr_out:
        return np.asarray(samples, dtype=np.float32)
    g = math.gcd(sr_in, sr_out)
    return resample_poly(samples, sr_out // g, sr_in // g).astype(np.float32)


def load_audio(path, sr=DEFAULT_SR):
    """Read the audio of a file as mono float32 samples at ``sr`` Hz.

    Parameters
    ----------
    path : str or os.PathLike
        Audio file (WAV, FLAC, OGG, MP3, ...) or video container with an audio track.
    sr : int, default 16000
        Output sampling rate in Hz.

    Returns
    -------
    numpy.ndarray, shape (n,), float32
        Samples in [-1, 1] (channel average), ``n / sr`` seconds long.

    Raises
    ------
    InputError
        If the file is missing, cannot be read or decoded, or has no audio track.
    """
    path = _check_exists(path)
    read = _read_soundfile(path)
    if read is None:
        read = _read_pyav(path)
    data, rate = read
    if data.shape[0] == 0:
        raise InputError("the audio contains no samples", path)
    mono = data.mean(axis=1) if data.shape[1] > 1 else data[:, 0]
    out = resample(mono, rate, sr)
    if not np.all(np.isfinite(out)):
        raise InputError("the audio contains NaN or infinite samples", path)
    return out


def duration(path):
    """Length of the audio of ``path`` in seconds (of the first audio track for videos).

    Raises
    ------
    InputError
        As :func:`load_audio`.
    """
    import soundfile as sf

    path = _check_exists(path)
    try:
        info = sf.info(str(path))
        if info.frames > 0 and info.samplerate > 0:
            return info.frames / info.samplerate
    except (sf.LibsndfileError, RuntimeError, TypeError, ValueError):
        pass
    # Container durations of MPEG streams are estimates; count the decoded samples instead.
    data, rate = _read_pyav(path)
    return data.shape[0] / rate


def write_wav(path, samples, sr=DEFAULT_SR):
    """Write mono samples as a 16-bit PCM WAV file, atomically.

    Parameters
    ----------
    path : str or os.PathLike
    samples : array_like, shape (n,)
        Float samples in [-1, 1] (clipped beyond).
    sr : int, default 16000
        Sampling rate in Hz.
    """
    import soundfile as sf

    samples = np.asarray(samples, dtype=np.float32)
    if samples.ndim != 1:
        raise ValueError(f"samples must be 1-D (mono), got shape {samples.shape}")
    if not np.all(np.isfinite(samples)):
        raise ValueError("samples contain NaN or infinite values")
    with atomic_path(path, suffix=".wav") as tmp:
        sf.write(str(tmp), np.clip(samples, -1.0, 1.0), int(sr), subtype="PCM_16", format="WAV")


def extract_audio(video_path, wav_path, sr=DEFAULT_SR):
    """Write the audio track of a video (or any audio file) as a 16-bit mono WAV at ``sr``.

    Parameters
    ----------
    video_path : str or os.PathLike
        Video container with an audio track, or an audio file.
    wav_path : str or os.PathLike
        Output WAV; written atomically, nothing is left behind on error.
    sr : int, default 16000

    Returns
    -------
    float
        Duration of the written audio in seconds.

    Raises
    ------
    InputError
        As :func:`load_audio`.
    """
    samples = load_audio(video_path, sr=sr)
    write_wav(wav_path, samples, sr)
    return samples.shape[0] / sr
