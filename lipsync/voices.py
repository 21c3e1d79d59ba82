"""espeak-ng voices: which exist, which writing systems each reads, what text it can say.

espeak-ng speaks any text it is given. What it cannot read it spells out as character
names: Japanese kana read by the ``en-us`` voice come out as "japanese letter" once per
character, an emoji as its name ("grinning face"), Cyrillic as letter names. Animated, that
is fluent nonsense. :func:`check_speakable` refuses such text before anything is spoken:

- a letter of a script the voice does not read (Unicode name, e.g. ``HIRAGANA LETTER KO``,
  against :func:`voice_scripts`);
- a pictograph or other symbol that espeak-ng reads by its Unicode name: emoji, dingbats,
  arrows, suits (category ``So``/``Sk`` from U+2000 on; ``°``, ``©``, currency and
  arithmetic signs read as words and are kept);
- text without a single word (``"…!?"``).

Which scripts a voice reads is a table by language (espeak-ng 1.52 as shipped in
``espeakng-loader``: a voice reads a script when its reading of it differs from spelling it).
Voices of non-Latin languages also read Latin words (espeak-ng switches to English for
them), except those that spell Latin letter by letter (``ja``, ``my``, ``ky``, ``ba``,
``cv``). A language not in the table reads Latin only.
"""

import functools
import unicodedata
from pathlib import Path

from lipsync.errors import InputError

DEFAULT_VOICE = "en-us"

#: Non-Latin scripts by language (the part of a voice name before the first ``-``).
_SCRIPTS = {
    "CYRILLIC": ("ru", "uk", "bg", "be", "mk", "sr", "kk", "ky", "tt", "ba", "cv"),
    "GREEK": ("el", "grc"),
    "ARABIC": ("ar", "fa", "ur", "sd", "ug"),
    "HEBREW": ("he",),
    "DEVANAGARI": ("hi", "mr", "ne", "sa", "kok", "bpy"),
    "BENGALI": ("bn", "as", "bpy"),
    "GURMUKHI": ("pa",),
    "GUJARATI": ("gu",),
    "ORIYA": ("or",),
    "TAMIL": ("ta",),
    "TELUGU": ("te",),
    "KANNADA": ("kn",),
    "MALAYALAM": ("ml",),
    "SINHALA": ("si",),
    "THAI": ("th",),
    "MYANMAR": ("my",),
    "GEORGIAN": ("ka",),
    "ARMENIAN": ("hy", "hyw"),
    "ETHIOPIC": ("am",),
    "HANGUL": ("ko",),
    "HIRAGANA": ("ja",),
    "KATAKANA": ("ja",),
    "CJK": ("ja", "cmn", "yue", "hak", "zh"),
    # full- and half-width forms: read by the CJK voices; the others read them badly
    "FULLWIDTH": ("ja", "cmn", "yue", "hak", "zh"),
    "HALFWIDTH": ("ja", "cmn", "yue", "hak", "zh"),
}
#: Languages that spell Latin words letter by letter instead of switching to English.
_SPELL_LATIN = ("ja", "my", "ky", "ba", "cv")


@functools.lru_cache(maxsize=1)
def available_voices():
    """Names of the espeak-ng voices in ``espeakng-loader``'s data, lower case, sorted."""
    import espeakng_loader

    lang = Path(espeakng_loader.get_data_path()) / "lang"
    return tuple(sorted({p.name.lower() for p in lang.rglob("*") if p.is_file()}))


def check_voice(voice):
    """Raise :class:`InputError` unless ``voice`` names an espeak-ng voice (any case)."""
    if not isinstance(voice, str) or voice.lower() not in available_voices():
        stem = str(voice).split("-")[0].lower()
        close = [v for v in available_voices() if v.split("-")[0] == stem]
        hint = f"voices of that language: {', '.join(close)}" if close else "see `espeak-ng --voices`"
        raise InputError(f"espeak-ng has no voice {voice!r} ({hint})")


def voice_scripts(voice):
    """The Unicode scripts (first word of a letter's name, e.g. ``"LATIN"``) ``voice`` reads."""
    language = voice.lower().split("-")[0]
    scripts = {script for script, languages in _SCRIPTS.items() if language in languages}
    if not scripts or language not in _SPELL_LATIN:
        scripts.add("LATIN")
    return frozenset(scripts)


def _script(char):
    return unicodedata.name(char, "UNKNOWN").split()[0]


def _read_by_name(char):
    return unicodedata.category(char) in ("So", "Sk") and ord(char) >= 0x2000


def unspeakable(text, voice=DEFAULT_VOICE):
    """The distinct characters of ``text`` that ``voice`` would spell out by name, in text order:
    letters of scripts it does not read, and pictographs and other symbols (module docstring)."""
    scripts, found = voice_scripts(voice), []
    for char in text:
        category = unicodedata.category(char)
        letter = category.startswith("L") and category != "Lm" and _script(char) not in scripts
        if (letter or _read_by_name(char)) and char not in found:
            found.append(char)
    return found


def check_speakable(text, voice=DEFAULT_VOICE):
    """Raise :class:`InputError` unless ``voice`` can say ``text`` as words.

    Raises
    ------
    InputError
        An unknown voice, text with no word, or characters the voice would spell out as
        their names (the message lists them and how to fix it).
    """
    from lipsync.alignment import tokenize  # the word rule of lipsync.tts.text_words too

    check_voice(voice)
    if not tokenize(text or ""):
        raise InputError(f"the text {text!r} contains no word to speak")
    bad = unspeakable(text, voice)
    if bad:
        shown = ", ".join(f"{char!r} ({unicodedata.name(char, 'unnamed').lower()})" for char in bad[:5])
        more = f" and {len(bad) - 5} more" if len(bad) > 5 else ""
        reads = " and ".join(sorted(s.lower() for s in voice_scripts(voice)))
        raise InputError(
            f"the voice {voice!r} (it reads {reads} letters) would spell out characters of {text!r} by "
            f"their names: {shown}{more}; choose a voice that reads them (the sheet's `voice` column, "
            "or `utterances.voice`) or write them as words"
        )
