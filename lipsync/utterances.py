"""Utterances to animate: their audio and phone timings, from any of the three inputs.

An utterance (one row of the utterance sheet, :class:`lipsync.sheets.Utterance`) gives its
speech in one of three ways; :func:`prepare_utterance` turns each into an
:class:`lipsync.alignment.Alignment` and a WAV file of the speech for the output:

``transcript`` (audio + transcript)
    The audio (any file :func:`lipsync.audio.load_audio` reads: WAV, FLAC, OGG, MP3, or the
    audio track of a video; any rate, any number of channels) is forced-aligned to the
    transcript with pocketsphinx (:func:`lipsync.alignment.align_transcript`, on a 16 kHz
    copy).
``textgrid`` (audio + TextGrid)
    Phone timings from a Praat TextGrid with a ``phones`` tier (and optionally ``words``),
    e.g. Montreal Forced Aligner output: stress-marked ARPAbet (``IH1``) and ``sil`` /
    ``sp`` / ``spn`` / empty silence labels are accepted. The audio must cover the
    alignment: audio shorter than the TextGrid by more than ``tolerance`` (one frame,
    1/30 s, by default) is an error. Audio longer than the TextGrid extends the alignment
    with silence, so the animation lasts as long as the sound.
``text``
    Speech synthesized by espeak-ng (:func:`lipsync.tts.speak`), with its phone timings.

Audio written (``audio_out``): 16-bit PCM mono WAV, atomically, at the source's own sample
rate (the channel average; e.g. 44.1 kHz stays 44.1 kHz) for ``transcript`` and
``textgrid``, at espeak-ng's 22.05 kHz for ``text``. Nothing is written when the utterance
fails.

Errors: every :class:`lipsync.errors.InputError` raised here starts with
``utterance '<id>':`` followed by the file and what is wrong (an unreadable audio file, an
unknown phone symbol, overlapping or zero/negative-length intervals, a TextGrid without a
``phones`` tier, an empty transcript, audio shorter than its alignment, a transcript that
cannot be aligned). Unsafe and duplicate ids are rejected earlier, by
:func:`lipsync.sheets.read_utterance_sheet`.

:func:`write_alignment_files` writes an alignment as a TextGrid (``words`` and ``phones``
tiers, :func:`lipsync.alignment.write_textgrid`) and, optionally, the phone at every output
frame as a TSV with columns ``frame`` (0-based), ``time`` (s, = frame / fps) and ``phone``.
"""

from pathlib import Path

import numpy as np

from lipsync.errors import InputError

#: Default output frame rate (frames/s); one frame is the default duration tolerance.
DEFAULT_FPS = 30.0
KINDS = ("transcript", "textgrid", "text")


def _where(utterance):
    return f"utterance {utterance.id!r}"


def _native_rate(path):
    """Sampling rate of the (first) audio track of ``path``, Hz."""
    import soundfile as sf

    try:
        return int(sf.info(str(path)).samplerate)
    except (sf.LibsndfileError, RuntimeError, TypeError, ValueError):
        pass
    import av

    try:
        with av.open(str(path)) as container:
            if container.streams.audio:
                return int(container.streams.audio[0].rate)
    except (av.FFmpegError, UnicodeDecodeError):
        pass
    return None  # load_audio reports why the file cannot be read


def read_speech(path):
    """Mono samples of an audio file at its own sampling rate.

    Parameters
    ----------
    path : str or os.PathLike
        Any file :func:`lipsync.audio.load_audio` reads.

    Returns
    -------
    samples : ndarray, (n,) float32
        Channel average, in [-1, 1].
    sample_rate : int
        Hz.

    Raises
    ------
    InputError
        Missing, unreadable or empty audio (naming the file).
    """
    from lipsync.audio import DEFAULT_SR, load_audio

    rate = _native_rate(path) or DEFAULT_SR
    return load_audio(path, sr=rate), rate


def prepare_utterance(utterance, audio_out, *, fps=DEFAULT_FPS, tolerance=None, voice="en-us", rate=175):
    """Phone timings of an utterance, and its audio written as WAV.

    Parameters
    ----------
    utterance : lipsync.sheets.Utterance
        ``kind`` one of ``"transcript"``, ``"textgrid"``, ``"text"`` (module docstring).
    audio_out : str or os.PathLike
        WAV file to write (atomically), only if the utterance is usable.
    fps : float
        Output frame rate; sets the default ``tolerance``.
    tolerance : float, optional
        Seconds the audio may be shorter than a TextGrid; default one frame, 1 / ``fps``.
    voice, rate
        espeak-ng voice (used where the utterance names none) and speaking rate
        (words/min) for ``text`` utterances.

    Returns
    -------
    lipsync.alignment.Alignment
        Words and phones tiling ``[0, duration]``; ``source`` is the utterance id.

    Raises
    ------
    InputError
        Message ``utterance '<id>': ...``, see the module docstring.
    """
    where = _where(utterance)
    tolerance = 1.0 / float(fps) if tolerance is None else float(tolerance)
    try:
        if utterance.kind == "transcript":
            alignment, samples, sr = _from_transcript(utterance, where)
        elif utterance.kind == "textgrid":
            alignment, samples, sr = _from_textgrid(utterance, where, tolerance)
        elif utterance.kind == "text":
            alignment, samples, sr = _from_text(utterance, where, utterance.voice or voice, rate)
        else:
            raise InputError(f"unknown kind {utterance.kind!r}, expected one of {', '.join(KINDS)}", where)
    except InputError as exc:
        if str(exc).startswith(where):
            raise
        raise InputError(str(exc), where) from None
    from lipsync.audio import write_wav

    write_wav(audio_out, samples, sr)
    return alignment


def _from_transcript(utterance, where):
    from lipsync.alignment import Alignment, align_transcript, tokenize

    if utterance.audio is None:
        raise InputError("kind 'transcript' needs an audio file", where)
    if not tokenize(utterance.transcript or ""):
        raise InputError(f"the transcript {utterance.transcript!r} is empty (no words to align)", where)
    samples, sr = read_speech(utterance.audio)
    alignment = align_transcript(samples, utterance.transcript, sr=sr, source=str(utterance.audio))
    return Alignment(alignment.words, alignment.phones, alignment.duration, source=utterance.id), samples, sr


def _from_textgrid(utterance, where, tolerance):
    from lipsync.alignment import Alignment, read_textgrid

    if utterance.audio is None or utterance.textgrid is None:
        raise InputError("kind 'textgrid' needs an audio file and a TextGrid", where)
    given = read_textgrid(utterance.textgrid)
    samples, sr = read_speech(utterance.audio)
    audio_s = samples.shape[0] / sr
    if audio_s < given.duration - tolerance:
        raise InputError(
            f"the audio {utterance.audio} lasts {audio_s:.3f} s, shorter than its alignment "
            f"{utterance.textgrid} ({given.duration:.3f} s) by more than {tolerance:.3f} s",
            where,
        )
    duration = max(audio_s, given.duration)
    return Alignment(given.words, given.phones, duration, source=utterance.id), samples, sr


def _from_text(utterance, where, voice, rate):
    from lipsync.alignment import Alignment
    from lipsync.tts import speak

    if not (utterance.text or "").strip():
        raise InputError("the text to speak is empty", where)
    speech = speak(utterance.text, voice=voice, rate=rate, source=where)
    duration = speech.samples.shape[0] / speech.sample_rate
    return (Alignment(speech.words, speech.phones, duration, source=utterance.id),
            speech.samples, speech.sample_rate)


def write_alignment_files(alignment, textgrid_path, labels_path=None, fps=DEFAULT_FPS, n_frames=None):
    """Write an alignment as a TextGrid and, optionally, per-frame phone labels.

    Parameters
    ----------
    alignment : lipsync.alignment.Alignment
    textgrid_path : str or os.PathLike
        TextGrid (long text format, ``words`` and ``phones`` tiers), written atomically.
    labels_path : str or os.PathLike, optional
        TSV ``frame``, ``time``, ``phone`` (module docstring), written atomically.
    fps : float
        Frame rate of the labels; frame t is at t / fps.
    n_frames : int, optional
        Number of label rows; default ceil(duration × fps).

    Returns
    -------
    ndarray of str, (n_frames,) or None
        The frame labels, if ``labels_path`` was given.
    """
    from lipsync.alignment import frame_labels, write_textgrid
    from lipsync.atomic import write_text

    write_textgrid(alignment, textgrid_path)
    if labels_path is None:
        return None
    if n_frames is None:
        n_frames = max(1, int(np.ceil(alignment.duration * float(fps) - 1e-9)))
    times = np.arange(int(n_frames)) / float(fps)
    labels = frame_labels(alignment, times)
    rows = ["frame\ttime\tphone"] + [f"{i}\t{t:.4f}\t{p}" for i, (t, p) in enumerate(zip(times, labels))]
    write_text(Path(labels_path), "\n".join(rows) + "\n")
    return labels
