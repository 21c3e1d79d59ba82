"""Text to speech with phone timings: espeak-ng's C API through ctypes.

The library and its voice data come from the ``espeakng-loader`` wheel
(``get_library_path()``, ``get_data_path()``), so nothing is needed from the system.
espeak-ng runs in synchronous mode (``AUDIO_OUTPUT_SYNCHRONOUS``) with phoneme events
enabled (``espeakINITIALIZE_PHONEME_EVENTS``); a synth callback collects the 16-bit audio
and the events. ``espeakEVENT_PHONEME`` events carry the sample position and the espeak
mnemonic of each phoneme (``'aU``, ``dZ``, ``_:``); ``espeakEVENT_WORD`` events the sample
position and the character span of each word.

Timing rules:

- a phone lasts from its event to the next phoneme event (the last one to the end of the
  audio); audio before the first event and pause mnemonics (``_``, ``_:`` …) are ``sil``;
- espeak reports a stop or affricate (p b t d k g ch jh) at its release; its closure is the
  run of digital silence just before, which espeak counts in the previous phone. The stop
  is moved back to the start of that run (at most :data:`MAX_CLOSURE_S`, and at most half
  of the previous phone), so that /p b/
  close the lips for their closure;
- a modifier mnemonic (``;``, palatalisation) extends the previous phone;
- a mnemonic standing for two ARPAbet phones (``aI@`` → ay er, ``@L`` → ah l) is split
  into equal halves; consecutive silences are merged;
- the words are the text's words (:func:`text_words`, the rule of
  :func:`lipsync.alignment.tokenize` with case kept), each from the start of its first
  phone to the end of its last. A word event's ``text_position`` (1-based characters)
  names the word that owns the phones after it. espeak-ng reads some word pairs as one
  dictionary entry ("in the", "of the", "on the", "No one") and emits a single word event
  for both; such a run is divided among its words in proportion to each word's phone
  count when spoken alone (:func:`_split_run`), so every word gets an interval.

espeak-ng keeps global state, so calls are serialised by a lock; the output is a
deterministic function of (text, voice, rate).
"""

import ctypes
import re
import threading
from pathlib import Path
from typing import NamedTuple

import numpy as np

from lipsync.errors import InputError

# espeak-ng mnemonic (en-us voice, stress marks removed) -> lipsync phones.
ESPEAK_TO_ARPABET = {
    # consonants
    "p": ("p",), "b": ("b",), "t": ("t",), "d": ("d",), "k": ("k",), "g": ("g",),
    "t#": ("t",), "t2": ("t",), "d#": ("d",), "?": ("t",), "x": ("k",),
    "f": ("f",), "v": ("v",), "T": ("th",), "D": ("dh",), "s": ("s",), "z": ("z",),
    "S": ("sh",), "Z": ("zh",), "h": ("hh",), "tS": ("ch",), "dZ": ("jh",),
    "m": ("m",), "n": ("n",), "N": ("ng",), "n-": ("n",), "m-": ("m",),
    "l": ("l",), "l#": ("l",), "l/": ("l",), "r": ("r",), "r-": ("er",), "j": ("y",), "w": ("w",),
    "@L": ("ah", "l"),
    ";": (),  # palatal modifier of the previous phoneme ("the animator"): no phone of its own
    # vowels
    "a": ("ae",), "aa": ("ae",), "a#": ("ah",), "A:": ("aa",), "A@": ("aa", "r"), "0": ("aa",),
    "A~": ("aa",), "O": ("ao",), "O:": ("ao",), "O2": ("ao",), "O@": ("ao", "r"), "o@": ("ao", "r"),
    "O~": ("ao",), "OI": ("oy",), "oU": ("ow",), "o": ("ow",), "U": ("uh",), "U@": ("uh", "r"),
    "u:": ("uw",), "V": ("ah",), "@": ("ah",), "@2": ("ah",), "@5": ("ah",), "@-": ("ah",),
    "3": ("er",), "3:": ("er",), "E": ("eh",), "e@": ("eh", "r"), "eI": ("ey",),
    "I": ("ih",), "I2": ("ih",), "I#": ("ih",), "i": ("iy",), "i:": ("iy",), "i::": ("iy",),
    "i@": ("iy", "ah"), "i@3": ("ih", "r"), "aI": ("ay",), "aI@": ("ay", "er"), "aI3": ("ay", "er"),
    "aU": ("aw",), "aU@": ("aw", "er"),
    # other voices (de, fr, es, it, pt, nl): the English phone with the nearest mouth shape
    # (opening, lip rounding; front rounded vowels as rounded ones)
    "e": ("ey",), "e:": ("ey",), "e-": ("ey",), "E:": ("eh",), "E~": ("eh",), "o:": ("ow",),
    "u": ("uw",), "y": ("uw",), "y:": ("uw",), "Y": ("uh",), "Y:": ("uw",), "W": ("uh",), "W~": ("uh",),
    "Wy": ("oy",), "OY": ("oy",), "A": ("aa",), "a:": ("aa",), "a-": ("ae",), "&": ("ah",), "&~": ("ah",),
    "&U~": ("aw",), "C": ("hh",), "X": ("hh",), "Q": ("g",), "B": ("b",), "R": ("r",), "R2": ("r",),
    "*": ("r",), "**": ("r",), "z2": ("z",), "ss": ("s",), "v#": ("v",), "ts": ("t", "s"), "pF": ("p", "f"),
    "n^": ("n", "y"), "l^": ("l", "y"), "J^": ("y",),
}  # fmt: skip

STOPS = frozenset({"p", "b", "t", "d", "k", "g", "ch", "jh"})
#: Longest stop closure taken from the preceding phone, seconds.
MAX_CLOSURE_S = 0.12
_QUIET = 16  # |int16 sample| at or below this is digital silence
_RELEASE_SLACK_S = 0.01  # the event may come this long after the silence ends

_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INITIALIZE_PHONEME_EVENTS = 0x0001
_CHARS_UTF8 = 1
_POS_CHARACTER = 1
_EVENT_WORD, _EVENT_PHONEME = 1, 7
_RATE = 1


class _EventId(ctypes.Union):
    _fields_ = [("number", ctypes.c_int), ("name", ctypes.c_char_p), ("string", ctypes.c_char * 8)]


class _Event(ctypes.Structure):
    _fields_ = [
        ("type", ctypes.c_int), ("unique_identifier", ctypes.c_uint), ("text_position", ctypes.c_int),
        ("length", ctypes.c_int), ("audio_position", ctypes.c_int), ("sample", ctypes.c_int),
        ("user_data", ctypes.c_void_p), ("id", _EventId),
    ]  # fmt: skip


_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.POINTER(_Event))


class Speech(NamedTuple):
    """Synthesized speech: unpacks as ``samples, sample_rate, phones, words``.

    Attributes
    ----------
    samples : ndarray, (n,) float32
        Mono audio in [-1, 1].
    sample_rate : int
        Hz (22050 for espeak-ng).
    phones : list of (start_s, end_s, phone)
        Contiguous from 0 to the end of the audio; lipsync phone labels (lower-case ARPAbet, ``sil``).
    words : list of (start_s, end_s, word)
        Every word of the text (:func:`text_words`), in order, non-overlapping, each
        covering its phones (positive length).
    """

    samples: np.ndarray
    sample_rate: int
    phones: list
    words: list

    @property
    def alignment(self):
        """The timings as a :class:`lipsync.alignment.Alignment`."""
        from lipsync.alignment import Alignment

        return Alignment(words=self.words, phones=self.phones, duration=len(self.samples) / self.sample_rate)


class _Engine:
    """The process-wide espeak-ng instance (its C state is global)."""

    def __init__(self):
        import espeakng_loader

        self.lib = ctypes.CDLL(espeakng_loader.get_library_path())
        self.lib.espeak_Initialize.restype = ctypes.c_int
        self.lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
        self.lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
        self.lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
        self.lib.espeak_Synth.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int,
                                          ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p]
        self.lib.espeak_ng_SetRandSeed.argtypes = [ctypes.c_long]
        self.data_parent = _steady_data_dir(Path(espeakng_loader.get_data_path()))
        self._chunks, self._events = [], []
        self._callback = _CALLBACK(self._collect)  # kept alive as long as the engine
        self._start()
        self.lock = threading.Lock()

    def _collect(self, wav, n_samples, events):
        if wav and n_samples > 0:
            self._chunks.append(np.ctypeslib.as_array(wav, shape=(n_samples,)).copy())
        i = 0
        while events[i].type != 0:
            e = events[i]
            if e.type == _EVENT_PHONEME:
                self._events.append((_EVENT_PHONEME, e.sample, e.id.string.decode("utf-8", "replace"), 0, 0))
            elif e.type == _EVENT_WORD:
                self._events.append((_EVENT_WORD, e.sample, "", e.text_position, e.length))
            i += 1
        return 0

    def _start(self):
        self.sample_rate = self.lib.espeak_Initialize(_AUDIO_OUTPUT_SYNCHRONOUS, 0, str(self.data_parent).encode(),
                                                      _INITIALIZE_PHONEME_EVENTS)
        if self.sample_rate <= 0:
            raise RuntimeError(f"espeak-ng failed to initialise with data in {self.data_parent}")
        self.lib.espeak_SetSynthCallback(self._callback)

    def synth(self, text, voice, rate):
        with self.lock:
            if self.lib.espeak_SetVoiceByName(f"{voice}+{_STEADY_VARIANT}".encode()) != 0:
                raise InputError(f"espeak-ng has no voice {voice!r}")
            self.lib.espeak_SetParameter(_RATE, int(rate), 0)
            # espeak adds random jitter to the voice; a fixed seed makes the output repeatable.
            self.lib.espeak_ng_SetRandSeed(0)
            self._chunks, self._events = [], []
            data = text.encode("utf-8") + b"\0"
            status = self.lib.espeak_Synth(data, len(data), 0, _POS_CHARACTER, 0, _CHARS_UTF8, None, None)
            if status != 0:
                raise RuntimeError(f"espeak_Synth failed with status {status}")
            audio = np.concatenate(self._chunks) if self._chunks else np.zeros(0, np.int16)
            return audio, list(self._events), self.sample_rate


_STEADY_VARIANT = "lipsync-steady"


def _steady_data_dir(data):
    """A private espeak-ng-data (symlinks to the wheel's) with a no-flutter voice variant.

    espeak-ng's pitch flutter and voice roughness run on counters that persist across
    messages in a process, so the same text comes out different on every call (timings
    by a few samples, amplitudes by up to 50 %); a variant with ``flutter 0`` and
    ``roughness 0`` makes the output a function of (text, voice, rate).
    The folder lives in the temp directory and is removed at exit.
    """
    import atexit
    import shutil
    import tempfile

    root = Path(tempfile.mkdtemp(prefix="lipsync-espeak-"))
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    mirror = root / "espeak-ng-data"
    for folder, target in ((data, mirror), (data / "voices", mirror / "voices"),
                           (data / "voices" / "!v", mirror / "voices" / "!v")):
        target.mkdir()
        for entry in folder.iterdir():
            if not (target / entry.name).exists() and entry.name not in ("voices", "!v"):
                (target / entry.name).symlink_to(entry)
    (mirror / "voices" / "!v" / _STEADY_VARIANT).write_text(
        f"language variant\nname {_STEADY_VARIANT}\nflutter 0\nroughness 0\n", encoding="ascii")
    return root


_ENGINE = None
_ENGINE_LOCK = threading.Lock()


def _engine():
    global _ENGINE
    with _ENGINE_LOCK:
        if _ENGINE is None:
            _ENGINE = _Engine()
        return _ENGINE


def espeak_to_arpabet(mnemonic):
    """lipsync phones for one espeak-ng mnemonic (en-us); pauses (``_…``) are ``("sil",)``.

    Raises
    ------
    KeyError
        If the mnemonic is not in :data:`ESPEAK_TO_ARPABET`.
    """
    name = mnemonic.lstrip("',%=")
    if name.startswith("_") or name == "":
        return ("sil",)
    if name.startswith("(") and name.endswith(")"):
        return ()  # a language switch, "(en)": no phone of its own
    return ESPEAK_TO_ARPABET[name]


def phoneme_events(text, voice="en-us", rate=175):
    """The raw espeak-ng phoneme events: a list of ``(sample, mnemonic)`` (stress marks kept)."""
    _, events, _ = _engine().synth(text, voice, rate)
    return [(sample, mnemonic) for kind, sample, mnemonic, _, _ in events if kind == _EVENT_PHONEME]


def speak(text, voice="en-us", rate=175, source=None):
    """Synthesize ``text`` and report its phone and word timings.

    Parameters
    ----------
    text : str
        Plain text (UTF-8).
    voice : str
        espeak-ng voice name (:func:`lipsync.voices.available_voices`); the mnemonic table
        is made for ``en-us`` and covers the other English voices and those of de, fr,
        es, it, pt and nl.
    rate : int
        Speaking rate in words per minute (espeak-ng accepts 80–450).
    source : str, optional
        Utterance id, named in error messages.

    Returns
    -------
    Speech
        ``(samples float32 (n,), sample_rate, phones, words)``; see :class:`Speech`.

    Raises
    ------
    InputError
        Empty text, text with no word or with characters the voice would spell out by
        name (:func:`lipsync.voices.check_speakable`), a rate outside 80–450, an unknown
        voice, or a phoneme espeak emitted that the mnemonic table does not cover (its
        message names the word).
    """
    from lipsync.voices import check_speakable

    if not isinstance(text, str) or not text.strip():
        raise InputError("text to speak is empty", source)
    if not 80 <= int(rate) <= 450:
        raise InputError(f"speaking rate must be 80-450 words per minute, got {rate}", source)
    try:
        check_speakable(text, voice)
        audio, events, sample_rate = _engine().synth(text, voice, rate)
    except InputError as exc:
        raise InputError(str(exc), source) from None
    phones, words = _timings(audio, events, sample_rate, text, source,
                             count_phones=lambda word: _phone_count(word, voice, rate))
    return Speech(audio.astype(np.float32) / 32768.0, sample_rate, phones, words)


def _phone_count(word, voice, rate):
    """Number of lipsync phones (pauses left out) espeak-ng speaks for ``word`` alone."""
    _, events, _ = _engine().synth(word, voice, rate)
    count = 0
    for kind, _, mnemonic, _, _ in events:
        if kind == _EVENT_PHONEME:
            try:
                count += sum(phone != "sil" for phone in espeak_to_arpabet(mnemonic))
            except KeyError:
                count += 1  # unmapped: speak() reports it if it occurs in the utterance
    return count


def _timings(audio, events, sr, text, source, count_phones):
    """Phone and word intervals (seconds) from the audio and the event list.

    ``count_phones(word) -> int`` is the number of lipsync phones of ``word`` spoken
    alone; it divides a phone run that espeak-ng read as one word among the text words
    it covers (see :func:`_split_run`).
    """
    n = len(audio)
    tokens = text_words(text)
    starts, labels, owner = [0], [("sil",)], [-1]
    word = -1  # the token the latest word event points at
    for kind, sample, mnemonic, text_position, _ in events:
        if kind == _EVENT_WORD:
            word = max(word, _token_at(tokens, text_position - 1))
            continue
        try:
            parts = espeak_to_arpabet(mnemonic)
        except KeyError:
            name = tokens[word][2] if word >= 0 else "?"
            raise InputError(f"espeak-ng phoneme {mnemonic!r} (in {name!r}) has no ARPAbet mapping", source) from None
        if not parts:
            continue  # a modifier: the previous phone goes on
        labels.append(parts)
        starts.append(min(max(int(sample), 0), n))
        owner.append(word)
    starts = np.maximum.accumulate(np.asarray(starts + [n]))
    starts = _closure_starts(audio, starts, labels, sr)
    phones, runs = [], {}
    for i, parts in enumerate(labels):
        a, b = starts[i], starts[i + 1]
        if b <= a:
            continue
        cuts = np.linspace(a, b, len(parts) + 1) / sr
        for j, phone in enumerate(parts):
            if phone == "sil" and phones and phones[-1][2] == "sil":
                phones[-1] = (phones[-1][0], float(cuts[j + 1]), "sil")
                continue
            phones.append((float(cuts[j]), float(cuts[j + 1]), phone))
            if phone != "sil" and owner[i] >= 0:
                runs.setdefault(owner[i], []).append(phones[-1][:2])
    return phones, _word_intervals(tokens, runs, count_phones)


def text_words(text):
    """The words of ``text`` with their character spans.

    The rule is :func:`lipsync.alignment.tokenize`'s without the lower-casing: runs of
    word characters, apostrophes and hyphens, stripped of leading and trailing
    apostrophes, hyphens and underscores (``"It's a well-known fact."`` -> ``It's``,
    ``a``, ``well-known``, ``fact``).

    Returns
    -------
    list of (start, end, word)
        ``text[start:end] == word``; character offsets, in text order.
    """
    words = []
    for match in re.finditer(r"[\w'\-]+", text):
        start, end = match.span()
        while start < end and text[start] in "'-_":
            start += 1
        while end > start and text[end - 1] in "'-_":
            end -= 1
        if start < end:
            words.append((start, end, text[start:end]))
    return words


def _token_at(tokens, char):
    """Index of the token holding character ``char`` (else the next one, else the last)."""
    for k, (start, end, _) in enumerate(tokens):
        if char < end:
            return k
    return len(tokens) - 1


def _word_intervals(tokens, runs, count_phones):
    """One ``(start_s, end_s, word)`` per token from the phone runs of the word events.

    ``runs`` maps a token index to the ``(start_s, end_s)`` of the phones spoken after a
    word event that points at it. A token without a run of its own (espeak-ng read it
    together with the one before, e.g. "in the", "No one") shares the run of the nearest
    earlier token that has one (the first tokens, if they have none, the first run).
    """
    if not runs:
        return []
    heads = sorted(runs)
    groups = {h: [] for h in heads}
    for k in range(len(tokens)):
        earlier = [h for h in heads if h <= k]
        groups[earlier[-1] if earlier else heads[0]].append(k)
    words = []
    for head in heads:
        members = groups[head]
        if len(members) == 1:
            spans = [(runs[head][0][0], runs[head][-1][1])]
        else:
            spans = _split_run(runs[head], [max(int(count_phones(tokens[k][2])), 1) for k in members])
        words.extend((s, e, tokens[k][2]) for k, (s, e) in zip(members, spans))
    return words


def _split_run(run, counts):
    """Divide a run of phones among consecutive words, in proportion to their phone counts.

    Parameters
    ----------
    run : list of (start_s, end_s)
        The run's phones in time order.
    counts : list of int
        Each word's phone count when spoken alone (at least 1).

    Returns
    -------
    list of (start_s, end_s)
        One interval per word, in order, non-overlapping, together covering the run.
        Word ``i`` ends after ``round(P * (n_1 + ... + n_i) / N)`` phones of the ``P``
        in the run (``N`` the sum of the counts; exact when espeak-ng did not change the
        words' phones by reading them together), each word keeping at least one phone.
        A run with fewer phones than words is cut in time instead, at the same
        fractions of its phone sequence, so that every word has a positive length.
    """
    P, k = len(run), len(counts)
    share = P * np.cumsum(counts)[:-1] / np.sum(counts)
    if P >= k:
        cut = np.rint(share).astype(int)
        for i in range(k - 1):  # each word keeps at least one phone
            cut[i] = min(max(cut[i], (cut[i - 1] if i else 0) + 1), P - (k - 1 - i))
        first, last = [0, *cut], [*cut, P]
        return [(run[a][0], run[b - 1][1]) for a, b in zip(first, last)]
    edges = np.array([s for s, _ in run] + [run[-1][1]])
    times = np.interp(np.concatenate([[0.0], share, [P]]), np.arange(P + 1), edges)
    return [(float(times[i]), float(times[i + 1])) for i in range(k)]


def _closure_starts(audio, starts, labels, sr):
    """Move each stop's start back over the digital silence of its closure."""
    starts = starts.copy()
    if len(audio) == 0:
        return starts
    quiet = np.abs(audio.astype(np.int32)) <= _QUIET
    index = np.arange(len(audio))
    last_quiet = np.maximum.accumulate(np.where(quiet, index, -1))
    last_loud = np.maximum.accumulate(np.where(~quiet, index, -1))
    slack, longest = int(_RELEASE_SLACK_S * sr), int(MAX_CLOSURE_S * sr)
    for i, parts in enumerate(labels):
        s = starts[i]
        if i == 0 or parts[0] not in STOPS or not 0 < s <= len(audio):
            continue
        q = last_quiet[s - 1]
        if q < 0 or s - 1 - q > slack:
            continue
        # the previous phone keeps at least half of its span
        starts[i] = min(max(last_loud[q] + 1, s - longest, (starts[i - 1] + s + 1) // 2), s)
    return starts
