"""Word and phone alignments of speech: forced alignment, GRID ``.align`` and TextGrid files.

An :class:`Alignment` holds the words and phones of one utterance as time intervals
``(start_s, end_s, label)`` in seconds. Phones are lower-case ARPAbet labels from
:data:`lipsync.arpabet.PHONES` and always tile ``[0, duration]``: gaps are ``sil``.
Words are the spoken words only (silence is the absence of a word).

Sources
-------
- :func:`align_transcript`: forced alignment of audio to its transcript with pocketsphinx
  (bundled en-us acoustic model and CMU dictionary), two passes on one decoder: the word
  pass (``set_align_text``) then the phone pass (``set_alignment``). Times are multiples of
  the 10 ms frame step. On the 200 GRID s1 clips the word boundaries are within 20 ms
  (median; 50 ms at the 90th percentile) of the corpus ``.align`` times
  (``python -m lipsync.bench alignment``). The result depends only on the audio and the
  transcript, not on what the process aligned before.
- :func:`align_grid`: word times from a GRID ``.align`` file, phones aligned inside them.
- :func:`read_textgrid` / :func:`write_textgrid`: Praat TextGrid files.

File formats
------------
GRID ``.align``
    One interval a line, ``start end word``, times in units of 1/25000 s, ``sil`` (and
    ``sp``) for silence, e.g. ``23750 29500 bin``.
TextGrid
    Praat TextGrid (long or short text format) with interval tiers named ``words`` and
    ``phones`` (case-insensitive; MFA's ``speaker - words`` naming is accepted). Phone
    labels may carry stress digits (``AH0``); empty, ``sil``, ``sp`` and ``spn`` intervals
    are silence. :func:`write_textgrid` writes the long text format with both tiers, empty
    word intervals between words and ``sil`` phone intervals.
"""

import functools
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lipsync.arpabet import SILENCE, normalize_phone
from lipsync.errors import InputError

#: Sampling rate of the pocketsphinx en-us model (Hz) and its frame rate (frames/s).
MODEL_SR = 16000
FRAME_RATE = 100
#: Audio whose samples all stay below this (-60 dBFS) holds no speech to align.
SILENT_PEAK = 1e-3

#: Units of GRID ``.align`` times per second.
GRID_TIME_UNITS = 25000

# Tolerance for comparing interval ends (s): far below one audio sample at 16 kHz.
_EPS = 1e-6
_SILENCE_WORDS = frozenset({"", "sil", "sp", "spn", "<sil>", "<s>", "</s>"})


def is_silence_word(label):
    """True for silence and non-speech word labels (``sil``, ``sp``, ``<sil>``, ``[NOISE]``, "")."""
    label = label.strip().lower()
    # pocketsphinx fillers look like [NOISE], <sil>, +NSN+
    return label in _SILENCE_WORDS or label[:1] in "[+<" and label[-1:] in "]+>"


def validate_intervals(intervals, duration, source=None, tier="phones"):
    """Check that intervals are sorted, do not overlap and lie in ``[0, duration]``.

    Parameters
    ----------
    intervals : sequence of (float, float, str)
        ``(start_s, end_s, label)``.
    duration : float
        Length of the utterance in seconds.
    source : str or os.PathLike, optional
        File or utterance id named in the error message.
    tier : str
        Tier name used in the error message.

    Returns
    -------
    list of (float, float, str)

    Raises
    ------
    InputError
        On a malformed interval, a negative or zero length, an interval before the
        previous one (unsorted or overlapping), or one outside ``[0, duration]``.
    """
    out = []
    prev_end = 0.0
    for i, item in enumerate(intervals):
        try:
            start, end, label = item
            start, end, label = float(start), float(end), str(label)
        except (TypeError, ValueError):
            raise InputError(f"{tier} interval {i} is not (start, end, label): {item!r}", source)
        where = f"{tier} interval {i} ({start:.3f}-{end:.3f} s {label!r})"
        if not (np.isfinite(start) and np.isfinite(end)):
            raise InputError(f"{where} has a non-finite time", source)
        if end <= start:
            raise InputError(f"{where} has a negative or zero length", source)
        if start < prev_end - _EPS:
            raise InputError(
                f"{where} starts before the previous interval ends at {prev_end:.3f} s "
                "(intervals must be sorted and must not overlap)",
                source,
            )
        if start < -_EPS or end > duration + _EPS:
            raise InputError(f"{where} lies outside the utterance [0, {duration:.3f}] s", source)
        out.append((max(start, 0.0), min(end, duration), label))
        prev_end = end
    return out


def _tile(phones, duration):
    """Fill the gaps of validated phone intervals with ``sil``; merge adjacent silences."""
    tiled = []
    t = 0.0
    for start, end, label in phones:
        if start - t > _EPS:
            tiled.append((t, start, SILENCE))
        else:
            start = t  # close gaps from float rounding so the tiling is exact
        if end > start:
            tiled.append((start, end, label))
            t = end
    if duration - t > _EPS or not tiled:
        tiled.append((t, duration, SILENCE))
    else:
        tiled[-1] = (tiled[-1][0], duration, tiled[-1][2])
    merged = []
    for start, end, label in tiled:
        if merged and label == SILENCE and merged[-1][2] == SILENCE:
            merged[-1] = (merged[-1][0], end, SILENCE)
        else:
            merged.append((start, end, label))
    return merged


@dataclass
class Alignment:
    """Words and phones of one utterance.

    Parameters
    ----------
    words : list of (float, float, str)
        Spoken words ``(start_s, end_s, word)``, sorted, not overlapping, no silence entries.
    phones : list of (float, float, str)
        Phones ``(start_s, end_s, phone)``, sorted, not overlapping. Labels are normalised
        with :func:`lipsync.arpabet.normalize_phone`; gaps are filled with ``sil`` so the
        phones tile ``[0, duration]``.
    duration : float
        Length of the utterance in seconds.
    source : str, optional
        File or utterance id the alignment comes from, named in error messages.

    Raises
    ------
    InputError
        If the intervals are unsorted, overlap, have a negative or zero length, lie
        outside ``[0, duration]``, or a phone label is unknown.
    """

    words: list
    phones: list
    duration: float
    source: str | None = field(default=None, compare=False)

    def __post_init__(self):
        src = self.source
        self.duration = float(self.duration)
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise InputError(f"utterance duration must be positive, got {self.duration}", src)
        self.words = validate_intervals(self.words, self.duration, src, "words")
        phones = validate_intervals(self.phones, self.duration, src, "phones")
        phones = [(s, e, normalize_phone(p, src)) for s, e, p in phones]
        self.phones = _tile(phones, self.duration)

    @property
    def phone_labels(self):
        """numpy.ndarray of str, shape (n_phones,): the phone labels in order."""
        return np.array([p for _, _, p in self.phones], dtype="<U3")

    @property
    def phone_times(self):
        """numpy.ndarray, shape (n_phones, 2): start and end of each phone in seconds."""
        return np.array([(s, e) for s, e, _ in self.phones], dtype=float).reshape(-1, 2)


def frame_labels(alignment, times):
    """The phone at each timestamp, e.g. at the video frame times.

    Parameters
    ----------
    alignment : Alignment, or a sequence of (start_s, end_s, label)
    times : array_like, shape (n,)
        Times in seconds. A phone ``[start, end)`` contains ``start`` but not ``end``.

    Returns
    -------
    numpy.ndarray of str, shape (n,)
        Phone labels; ``sil`` outside every phone (:func:`lipsync.phone_features.phone_labels_at`,
        the one place that gives a time its phone).
    """
    from lipsync.phone_features import phone_labels_at

    return phone_labels_at(getattr(alignment, "phones", alignment), times)


# --------------------------------------------------------------------------------------
# pocketsphinx forced alignment


#: Pruning beams that keep every path of the one word sequence of a forced alignment.
_WIDE_BEAMS = dict(beam=1e-200, wbeam=1e-200, pbeam=1e-200, lpbeam=1e-200, lponlybeam=1e-200)
#: Audio with less than this share of its energy above :data:`NARROWBAND_HZ` is narrowband
#: (recorded at 8-12 kHz, or telephone audio).
NARROWBAND_SHARE = 1e-5
NARROWBAND_HZ = 6000


@functools.lru_cache(maxsize=2)
def _decoder(narrowband=False):
    """A quiet pocketsphinx decoder with the bundled en-us model and CMU dictionary.

    Loading the model and dictionary is repeated work, so one decoder of each kind is kept
    per process (decoders are not thread-safe: align from one thread per process).

    The 16 kHz model fits narrowband speech (recorded at 8-12 kHz, telephone audio:
    nothing above 4-6 kHz) badly, and the default pruning beams then drop every path of
    many such utterances ("could not align", though the transcript matches). For
    narrowband audio the decoder keeps all paths of the one word sequence
    (``narrowband=True``), with which they align, their word boundaries as close to the
    truth as those of wideband speech. Wideband audio keeps the default beams: their
    pruning also rejects most transcripts that do not match the speech, which a search
    without pruning aligns anyway.
    """
    import pocketsphinx

    pocketsphinx.set_loglevel("FATAL")
    return pocketsphinx.Decoder(
        hmm=pocketsphinx.get_model_path("en-us/en-us"),
        dict=pocketsphinx.get_model_path("en-us/cmudict-en-us.dict"),
        lm=None,
        samprate=MODEL_SR,
        frate=FRAME_RATE,
        # The word pass's bestpath rescoring can leave 1-frame silences that the phone
        # pass cannot align (3-state HMMs need 3 frames); the Viterbi path has none.
        bestpath=False,
        cmn="batch",  # offline: normalise with the mean of the whole utterance
        loglevel="FATAL",
        logfn=os.devnull,
        **(_WIDE_BEAMS if narrowband else {}),
    )


def is_narrowband(samples, sr=MODEL_SR):
    """Whether mono ``samples`` at ``sr`` Hz hold next to nothing above 6 kHz.

    True for audio recorded at 8-12 kHz and resampled, and for wideband files of
    telephone-band sound (:data:`NARROWBAND_SHARE` of the energy or less above
    :data:`NARROWBAND_HZ`).
    """
    x = np.asarray(samples, dtype=float)
    power = np.abs(np.fft.rfft(x - x.mean())) ** 2
    freqs = np.fft.rfftfreq(len(x), 1.0 / sr)
    total = power.sum()
    return bool(total > 0 and power[freqs > NARROWBAND_HZ].sum() < NARROWBAND_SHARE * total)


def tokenize(transcript):
    """Split a transcript into lower-case dictionary words.

    Punctuation other than apostrophes and inner hyphens is dropped
    (``"Bin blue, at F2 now!"`` -> ``["bin", "blue", "at", "f2", "now"]``).
    """
    text = re.sub(r"[^\w'\-]+", " ", str(transcript).lower())
    words = [w.strip("'-_") for w in text.split()]
    return [w for w in words if w]


def _as_model_audio(audio, sr, source):
    """(int16 PCM bytes at 16 kHz, duration s, source, narrowband) from samples or an audio path."""
    from lipsync.audio import load_audio, resample

    if isinstance(audio, (str, os.PathLike)):
        source = audio if source is None else source
        samples = load_audio(audio, sr=MODEL_SR)
    else:
        samples = np.asarray(audio, dtype=np.float32)
        if samples.ndim != 1:
            raise InputError(f"audio must be mono samples (n,), got shape {samples.shape}", source)
        if not np.all(np.isfinite(samples)):
            raise InputError("audio contains NaN or infinite samples", source)
        samples = resample(samples, sr, MODEL_SR)
    # The decoder needs a few frames at least; 0.1 s is shorter than any word.
    if samples.shape[0] < MODEL_SR // 10:
        seconds = samples.shape[0] / MODEL_SR
        raise InputError(f"audio is too short to align ({seconds:.3f} s)", source)
    peak = float(np.max(np.abs(samples)))
    if peak < SILENT_PEAK:
        level = "digital silence" if peak == 0 else f"peak level {20 * np.log10(peak):.0f} dBFS"
        raise InputError(f"the audio is silent ({level}): there is no speech to align", source)
    pcm = (np.clip(samples, -1.0, 1.0) * 32767.0).astype("<i2").tobytes()
    return pcm, samples.shape[0] / MODEL_SR, source, is_narrowband(samples)


def _check_words(decoder, words, source):
    if not words:
        raise InputError("the transcript is empty (no words to align)", source)
    missing = [w for w in words if decoder.lookup_word(w) is None]
    if missing:
        raise InputError(
            "words not in the pronunciation dictionary (CMU dict): "
            + ", ".join(repr(w) for w in dict.fromkeys(missing))
            + "; spell them as dictionary words or provide a TextGrid",
            source,
        )


def _decode(decoder, pcm, words, source, narrowband):
    decoder.start_utt()
    decoder.process_raw(pcm, no_search=False, full_utt=True)
    try:
        decoder.end_utt()
    except RuntimeError:  # the phone pass found no path through the audio
        _unaligned(words, source, narrowband)


def _unaligned(words, source, narrowband):
    # Not knowing what state a failed search leaves behind, the next alignment gets a
    # fresh decoder.
    _decoder.cache_clear()
    text = " ".join(words)
    text = text if len(text) <= 80 else text[:77] + "..."
    audio = ("this narrowband audio (nothing above 6 kHz: recorded at 8-12 kHz or telephone band; "
             "searched without pruning)" if narrowband else "the audio")
    raise InputError(f"could not align the transcript {text!r} to {audio} (does the transcript match the speech?)",
                     source)


def _force_align(pcm, words, source, narrowband=False):
    """Run both pocketsphinx passes; [(word, [(start_frame, n_frames, phone), ...]), ...]."""
    decoder = _decoder(narrowband)
    _check_words(decoder, words, source)
    # Feature extraction keeps state between utterances, which moves boundaries of the
    # next clip by a frame or two; resetting it makes every alignment independent of
    # what was aligned before (equal to a fresh decoder's, for reproducible outputs).
    decoder.reinit_feat()
    decoder.set_align_text(" ".join(words))
    _decode(decoder, pcm, words, source, narrowband)
    if decoder.hyp() is None:
        _unaligned(words, source, narrowband)
    try:
        decoder.set_alignment()
    except RuntimeError:
        _unaligned(words, source, narrowband)
    _decode(decoder, pcm, words, source, narrowband)
    alignment = decoder.get_alignment()
    if alignment is None:
        _unaligned(words, source, narrowband)
    out = []
    for word in alignment:
        # alternate pronunciations are named word(2), word(3)...
        name = re.sub(r"\(\d+\)$", "", word.name)
        out.append((name, [(p.start, p.duration, p.name) for p in word]))
    return out


def _intervals_from_frames(aligned, duration, source):
    """Word and phone intervals in seconds from the frame-level result of _force_align."""
    words, phones = [], []
    for name, segs in aligned:
        seg_phones = []
        for start, n, label in segs:
            s = start / FRAME_RATE
            e = min((start + n) / FRAME_RATE, duration)
            if e > s:
                seg_phones.append((s, e, normalize_phone(label, source)))
        if not seg_phones:
            continue
        phones.extend(seg_phones)
        if not is_silence_word(name):
            words.append((seg_phones[0][0], seg_phones[-1][1], name))
    return words, phones


def align_transcript(audio, transcript, *, sr=MODEL_SR, source=None):
    """Forced-align audio to its transcript: word and phone times.

    Parameters
    ----------
    audio : numpy.ndarray, shape (n,), or str or os.PathLike
        Mono samples at ``sr`` Hz, or a path read with :func:`lipsync.audio.load_audio`.
    transcript : str
        The words spoken, in order (case and punctuation are ignored).
    sr : int, default 16000
        Sampling rate of ``audio`` in Hz (resampled to 16 kHz for the model).
    source : str, optional
        Clip or file id named in error messages (defaults to the audio path).

    Returns
    -------
    Alignment
        Phone boundaries on the 10 ms frame grid; ``duration = n / sr``.

    Raises
    ------
    InputError
        If the transcript is empty, a word is not in the CMU dictionary, or the
        transcript cannot be aligned to the audio.
    """
    words = tokenize(transcript)
    if not words:
        raise InputError("the transcript is empty (no words to align)", source)
    pcm, dur, source, narrowband = _as_model_audio(audio, sr, source)
    aligned = _force_align(pcm, words, source, narrowband)
    word_iv, phone_iv = _intervals_from_frames(aligned, dur, source)
    return Alignment(word_iv, phone_iv, dur, source=None if source is None else str(source))


# --------------------------------------------------------------------------------------
# GRID .align files


def read_grid_align(path):
    """Read a GRID ``.align`` file.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    list of (float, float, str)
        All intervals in seconds, silence (``sil``, ``sp``) included, in file order.

    Raises
    ------
    InputError
        If the file is missing, a line is not ``start end word``, or the intervals are
        unsorted, overlapping or of negative length.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("no such file", path)
    rows = []
    text = path.read_text(encoding="utf-8", errors="replace")
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split()
        try:
            if len(parts) != 3:
                raise ValueError
            start, end = int(parts[0]) / GRID_TIME_UNITS, int(parts[1]) / GRID_TIME_UNITS
        except ValueError:
            raise InputError(f"line {lineno} is not 'start end word' in 1/25000 s: {line!r}", path)
        rows.append((start, end, parts[2]))
    if not rows:
        raise InputError("no intervals in the .align file", path)
    validate_intervals(rows, rows[-1][1], path, "words")
    return rows


def grid_transcript(path):
    """The transcript of a GRID ``.align`` file: its words without silences, space separated."""
    return " ".join(w for _, _, w in read_grid_align(path) if not is_silence_word(w))


def align_grid(align_path, audio, *, sr=MODEL_SR, source=None):
    """Alignment of a GRID clip: word times from its ``.align`` file, phones inside them.

    The phones come from a pocketsphinx forced alignment of the whole utterance to the
    ``.align`` words (whole-utterance cepstral normalisation and cross-word context), and
    each word's phone boundaries are mapped linearly from the pocketsphinx word span onto
    the ``.align`` word span, so the word times are exactly those of the file. (Aligning
    each word's audio segment on its own was less accurate: ~10 ms median phone-boundary
    error where the two aligners agree on the word, and no alignment at all for words
    shorter than 3 frames per phone, e.g. a 60 ms "at".)

    Parameters
    ----------
    align_path : str or os.PathLike
        GRID ``.align`` file (see :func:`read_grid_align`).
    audio : numpy.ndarray, shape (n,), or str or os.PathLike
        The clip's audio at ``sr`` Hz, or a path to it (e.g. the ``.mpg``).
    sr : int, default 16000
    source : str, optional
        Clip id for error messages (defaults to the ``.align`` path).

    Returns
    -------
    Alignment
        ``duration`` is the audio length; ``.align`` times beyond it are clipped.

    Raises
    ------
    InputError
        If the file is unreadable, a word is not in the dictionary, a word starts after
        the end of the audio, or the words cannot be aligned to the audio.
    """
    source = align_path if source is None else source
    rows = read_grid_align(align_path)
    ref = [(s, e, w.lower()) for s, e, w in rows if not is_silence_word(w)]
    words = [w for _, _, w in ref]
    if not words:
        raise InputError("the .align file has no words (only silence)", source)
    pcm, dur, _, narrowband = _as_model_audio(audio, sr, source)
    late = [w for s, _, w in ref if s >= dur]
    if late:
        raise InputError(f"words start after the end of the audio ({dur:.3f} s): {late}", source)
    aligned = [(name, segs) for name, segs in _force_align(pcm, words, source, narrowband)
               if not is_silence_word(name) and segs]  # fmt: skip
    if [name for name, _ in aligned] != words:
        got = [name for name, _ in aligned]
        raise InputError(f"pocketsphinx aligned the words {got}, expected {words}", source)
    word_iv, phone_iv = [], []
    for (r0, r1, word), (_, segs) in zip(ref, aligned):
        r1 = min(r1, dur)
        f0 = segs[0][0]
        f1 = segs[-1][0] + segs[-1][1]
        scale = (r1 - r0) / (f1 - f0)
        bounds = [r0 + (start - f0) * scale for start, _, _ in segs] + [r1]
        for (_, _, label), s, e in zip(segs, bounds[:-1], bounds[1:]):
            if e > s:
                phone_iv.append((s, e, normalize_phone(label, source)))
        word_iv.append((r0, r1, word))
    return Alignment(word_iv, phone_iv, dur, source=str(source))


# --------------------------------------------------------------------------------------
# TextGrid files

_WORD_TIERS = ("words", "word")
_PHONE_TIERS = ("phones", "phone")


def _find_tier(tg, names):
    for tier_name in tg.tierNames:
        # MFA names the tiers of multi-speaker files "speaker - words"
        if tier_name.split(" - ")[-1].strip().lower() in names:
            return tg.getTier(tier_name)
    return None


def read_textgrid(path):
    """Read words and phones from a Praat TextGrid (e.g. Montreal Forced Aligner output).

    Parameters
    ----------
    path : str or os.PathLike
        TextGrid with interval tiers ``words`` (optional) and ``phones``.

    Returns
    -------
    Alignment
        ``duration`` is the TextGrid's end time (its start must be 0).

    Raises
    ------
    InputError
        If the file is missing or not a TextGrid, has no ``phones`` tier, or its
        intervals overlap, are unsorted or carry unknown phone symbols.
    """
    from praatio import textgrid
    from praatio.utilities import errors as praatio_errors

    path = Path(path)
    if not path.is_file():
        raise InputError("no such file", path)
    try:
        tg = textgrid.openTextgrid(str(path), includeEmptyIntervals=False, reportingMode="silence")
    except (praatio_errors.PraatioException, ValueError, IndexError, KeyError,
            UnicodeDecodeError, AttributeError) as exc:  # fmt: skip
        raise InputError(f"not a readable TextGrid ({type(exc).__name__}: {exc})", path)
    phones_tier = _find_tier(tg, _PHONE_TIERS)
    if phones_tier is None:
        raise InputError(
            f"no 'phones' tier in the TextGrid (tiers: {list(tg.tierNames)})", path
        )
    if abs(tg.minTimestamp) > _EPS:
        raise InputError(f"the TextGrid starts at {tg.minTimestamp} s, expected 0", path)
    words_tier = _find_tier(tg, _WORD_TIERS)
    word_entries = [] if words_tier is None else words_tier.entries
    words = [(e.start, e.end, e.label.strip()) for e in word_entries
             if not is_silence_word(e.label)]  # fmt: skip
    phones = [(e.start, e.end, e.label) for e in phones_tier.entries]
    return Alignment(words, phones, tg.maxTimestamp, source=str(path))


def write_textgrid(alignment, path):
    """Write an alignment as a long-format Praat TextGrid with ``words`` and ``phones`` tiers.

    The file is written atomically. Word gaps are empty intervals; phones are written as
    they are (``sil`` included), so :func:`read_textgrid` returns an equal alignment.
    """
    from praatio import textgrid

    from lipsync.atomic import atomic_path

    tg = textgrid.Textgrid(0.0, alignment.duration)
    for name, entries in (("words", alignment.words), ("phones", alignment.phones)):
        tg.addTier(textgrid.IntervalTier(name, list(entries), 0.0, alignment.duration))
    with atomic_path(path, suffix=".TextGrid") as tmp:
        tg.save(str(tmp), format="long_textgrid", includeBlankSpaces=True, reportingMode="error")
