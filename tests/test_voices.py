"""espeak-ng voices and what they can say (lipsync.voices), through speak() and the sheet."""

import pytest

from lipsync.errors import InputError
from lipsync.tts import speak
from lipsync.voices import available_voices, check_speakable, unspeakable, voice_scripts


def test_voices_are_those_of_the_wheel():
    voices = available_voices()
    assert {"en-us", "en-gb-x-rp", "de", "fr", "es", "ja", "ru", "cmn"} <= set(voices)


def test_unknown_voice_names_the_voices_of_its_language():
    with pytest.raises(InputError, match="no voice 'en-gb'.*en-gb-x-rp"):
        check_speakable("hello", "en-gb")


@pytest.mark.parametrize(("text", "voice", "bad"), [
    ("こんにちは", "en-us", "こんにちは"),            # read as "japanese letter" five times
    ("I ♥ NY 😀", "en-us", "♥😀"),                  # "black heart suit", "grinning face"
    ("Привет мир", "de", "Приветм"),                # distinct characters, in order
    ("ＡＢＣ", "en-us", "ＡＢＣ"),                      # full-width forms, spelled out badly
    ("hello", "ja", "helo"),                          # the ja voice spells Latin letters
])
def test_text_the_voice_would_spell_out_is_refused(text, voice, bad):
    assert "".join(unspeakable(text, voice)) == bad
    with pytest.raises(InputError, match="would spell out characters"):
        speak(text, voice=voice, source="line7")


@pytest.mark.parametrize(("text", "voice"), [
    ("Guten Morgen, wie geht es dir?", "de"), ("Привет мир", "ru"), ("hello", "ru"), ("こんにちは", "ja"),
    ("Café naïve, 20° C, 5 € & 100 %", "en-us"), ("ABC", "en-us"),
])
def test_text_the_voice_reads_passes(text, voice):
    check_speakable(text, voice)


@pytest.mark.parametrize("text", ["…!?", "--", "  ♪  "])
def test_text_with_no_word_is_refused(text):
    with pytest.raises(InputError, match="line3:.*(no word to speak|spell out)"):
        speak(text, source="line3")


def test_scripts_of_a_voice():
    assert voice_scripts("en-us") == {"LATIN"}
    assert voice_scripts("ru") == {"CYRILLIC", "LATIN"}
    assert "LATIN" not in voice_scripts("ja")


@pytest.mark.parametrize(("voice", "text", "words"), [
    ("de", "Zwölf Boxkämpfer jagen Viktor quer über den Deich.", 8),
    ("fr", "Le chat dort sur le canapé.", 6),
    ("es", "¿Dónde está la biblioteca?", 4),
    ("en-gb-x-rp", "Would you like a cup of tea?", 7),
])
def test_other_voices_speak_with_mapped_phones(voice, text, words):
    speech = speak(text, voice=voice)
    assert len(speech.words) == words
    assert sum(label != "sil" for _, _, label in speech.phones) >= words
    assert speak(text, voice=voice).samples.tobytes() != speak(text).samples.tobytes()  # not the en-us voice


def _sheet(path, rows):
    path.write_text("\n".join("\t".join(r) for r in rows) + "\n", encoding="utf-8")
    return path


def test_sheet_voice_column_and_run_default(tmp_path):
    from lipsync.sheets import read_utterance_sheet

    sheet = _sheet(tmp_path / "u.tsv", [["id", "text", "voice"], ["a", "Guten Morgen", "de"], ["b", "Good morning", ""]])
    a, b = read_utterance_sheet(sheet, voice="en-gb-x-rp")
    assert (a.voice, b.voice) == ("de", "en-gb-x-rp")


def test_sheet_refuses_unspeakable_text_naming_the_line(tmp_path):
    from lipsync.sheets import read_utterance_sheet

    sheet = _sheet(tmp_path / "u.tsv", [["id", "text"], ["ok", "Hello there"], ["jp", "こんにちは"]])
    with pytest.raises(InputError, match=r"u.tsv: line 3: utterance 'jp': the voice 'en-us'.*'こ' \(hiragana letter ko\)"):
        read_utterance_sheet(sheet)
    # the line's voice reads it
    _sheet(sheet, [["id", "text", "voice"], ["ok", "Hello there", ""], ["jp", "こんにちは", "ja"]])
    assert read_utterance_sheet(sheet)[1].voice == "ja"


def test_sheet_refuses_a_line_without_words(tmp_path):
    from lipsync.sheets import read_utterance_sheet

    sheet = _sheet(tmp_path / "u.tsv", [["id", "text"], ["dots", "…!?"]])
    with pytest.raises(InputError, match="line 2: utterance 'dots': the text '…!\\?' contains no word"):
        read_utterance_sheet(sheet)


def test_sheet_refuses_a_voice_on_a_line_without_text(tmp_path):
    from lipsync.sheets import read_utterance_sheet

    (tmp_path / "a.wav").write_bytes(b"x")
    sheet = _sheet(tmp_path / "u.tsv", [["id", "audio", "transcript", "voice"], ["a", "a.wav", "hi", "de"]])
    with pytest.raises(InputError, match="line 2: utterance 'a' has a voice but no text"):
        read_utterance_sheet(sheet)
