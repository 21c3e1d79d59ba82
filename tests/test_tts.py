"""Tests of espeak-ng text to speech with phone timings (real espeak-ng, no mocks)."""

import numpy as np
import pytest

from lipsync.alignment import tokenize
from lipsync.arpabet import PHONES
from lipsync.demo.sentences import NOVEL, TRAINING
from lipsync.errors import InputError
from lipsync.tts import ESPEAK_TO_ARPABET, _split_run, espeak_to_arpabet, phoneme_events, speak, text_words

PANGRAMS = [
    "The quick brown fox jumps over the lazy dog.",
    "Pack my box with five dozen liquor jugs.",
    "How vexingly quick daft zebras jump!",
    "Sphinx of black quartz, judge my vow.",
    "Jackdaws love my big sphinx of quartz.",
    "Waltz, bad nymph, for quick jigs vex.",
    "She sells sea shells by the sea shore, measuring the treasure.",
    "Thin thistles, though, are everywhere in the north.",
    "Choose a judge who enjoys the genre of beige garage singing.",
    "Our royal employer bought a house near the church tower.",
    "Would you look at the poor tourists during their tour?",
    "Air, hair, fire, hour, year, sure, pure, cure, more, car.",
    "Bottle, button, little, kitten, mountain, rhythm.",
    "She waits while the animator moves the mouth of the owl.",
]


def test_every_emitted_mnemonic_is_mapped():
    seen = set()
    for text in PANGRAMS:
        seen.update(m for _, m in phoneme_events(text))
    unmapped = sorted(m for m in seen if not m.lstrip("',%=").startswith("_") and m.lstrip("',%=") not in ESPEAK_TO_ARPABET)
    assert unmapped == []
    produced = {p for m in seen for p in espeak_to_arpabet(m)}
    assert produced <= set(PHONES)
    assert len(produced) >= 36  # the pangram set exercises nearly the whole phone set


def test_speak_output_and_timings():
    text = "The quick brown fox jumps over the lazy dog."
    samples, sr, phones, words = speak(text)
    assert samples.dtype == np.float32 and samples.ndim == 1 and sr == 22050
    assert 0.05 < np.abs(samples).max() <= 1.0
    duration = samples.size / sr
    assert 1.5 < duration < 5.0
    assert phones[0][0] == 0.0 and phones[-1][1] == pytest.approx(duration)
    for (s0, e0, _), (s1, _, _) in zip(phones, phones[1:]):
        assert e0 == pytest.approx(s1) and s0 < e0
    assert all(p in PHONES for _, _, p in phones)
    labels = [p for _, _, p in phones if p != "sil"]
    assert labels[:6] == ["dh", "ah", "k", "w", "ih", "k"]
    assert [w for _, _, w in words] == text.rstrip(".").split()
    for (ws, we, _), (ns, _, _) in zip(words, words[1:]):
        assert ws < we <= ns + 1e-9


def test_word_espeak_merges_into_the_previous_one_keeps_its_interval():
    # espeak-ng reads "in the" as one dictionary entry: one word event for two words
    text = "A boy enjoyed the noisy toys in the shop"
    _, _, phones, words = speak(text)
    assert [w for _, _, w in words] == text.split()
    (in_start, in_end, _), (the_start, the_end, _) = words[6], words[7]
    inside = [(s, e, p) for s, e, p in phones if in_start - 1e-9 <= s and e <= the_end + 1e-9]
    assert [p for _, _, p in inside] == ["ih", "n", "dh", "ah"]
    assert in_start == inside[0][0] and in_end == inside[1][1]
    assert the_start == inside[2][0] and the_end == inside[3][1]


def test_merged_leading_word():
    # "No one" is one espeak-ng entry as well; n ow | w ah n
    _, _, phones, words = speak("No one knew")
    assert [w for _, _, w in words] == ["No", "one", "knew"]
    labels = [[p for s, e, p in phones if ws - 1e-9 <= s and e <= we + 1e-9] for ws, we, _ in words]
    assert labels == [["n", "ow"], ["w", "ah", "n"], ["n", "uw"]]


@pytest.mark.parametrize("text", TRAINING + NOVEL + (
    "It's a well-known fact, isn't it?",  # espeak's word events name "It", "well", "isn"
    "In 1995 I paid $3.50 for 2 apples.",  # several word events inside one number
))
def test_words_tier_is_the_texts_words(text):
    samples, sr, phones, words = speak(text)
    assert [w.lower() for _, _, w in words] == tokenize(text)
    duration = samples.size / sr
    for start, end, _ in words:
        assert 0.0 <= start < end <= duration
        spoken = [p for s, e, p in phones if start - 1e-9 <= s and e <= end + 1e-9]
        assert spoken and "sil" not in spoken  # each word covers phones of its own
    for (_, end, _), (start, _, _) in zip(words, words[1:]):
        assert end <= start


def test_text_words_follow_tokenize():
    texts = PANGRAMS + list(TRAINING) + ["It's a well-known fact, isn't it?", "'Quoted' -dash- F2_ now!"]
    for text in texts:
        spans = text_words(text)
        assert [w.lower() for _, _, w in spans] == tokenize(text)
        assert all(text[a:b] == w for a, b, w in spans)


def test_split_run_in_proportion_to_phone_counts():
    run = [(0.0, 0.1), (0.1, 0.2), (0.25, 0.3), (0.3, 0.5)]
    assert _split_run(run, [2, 2]) == [(0.0, 0.2), (0.25, 0.5)]
    # counts that do not add up to the run (espeak changed a word): rounded share, 3:2 of 4
    assert _split_run(run, [3, 2]) == [(0.0, 0.2), (0.25, 0.5)]
    # every word keeps at least one phone
    assert _split_run(run, [10, 1, 1]) == [(0.0, 0.2), (0.25, 0.3), (0.3, 0.5)]


def test_split_run_with_fewer_phones_than_words_cuts_in_time():
    spans = _split_run([(1.0, 1.3)], [1, 2])
    np.testing.assert_allclose(spans, [(1.0, 1.1), (1.1, 1.3)])


def test_speak_is_deterministic():
    text = "Hello, world! Lip sync needs repeatable speech."
    a, b = speak(text), speak(text)
    np.testing.assert_array_equal(a.samples, b.samples)
    assert a.phones == b.phones and a.words == b.words


def test_stop_closure_is_part_of_the_stop():
    samples, sr, phones, _ = speak("Bob bought a pepper.")
    # voiceless stops: espeak's closure is digital silence (a voiced /b/ has a voice bar)
    stops = [(s, e) for s, e, p in phones if p in ("p", "t", "k") and s > 0.05]
    assert len(stops) >= 3
    for s, e in stops:
        head = samples[int(s * sr): int(s * sr) + int(0.01 * sr)]
        assert np.abs(head).max() < 1e-3, "a stop starts with its (silent) closure"


def test_rate_changes_duration():
    slow = speak("Animation of the mouth follows the phones.", rate=120)
    fast = speak("Animation of the mouth follows the phones.", rate=300)
    assert fast.samples.size < 0.7 * slow.samples.size
    assert [p for _, _, p in fast.phones if p != "sil"] == [p for _, _, p in slow.phones if p != "sil"]


def test_alignment_from_speech():
    speech = speak("Good morning.")
    alignment = speech.alignment
    assert alignment.duration == pytest.approx(speech.samples.size / speech.sample_rate)
    assert [w for _, _, w in alignment.words] == ["Good", "morning"]


def test_empty_text():
    with pytest.raises(InputError, match="utt9.*empty"):
        speak("  ", source="utt9")


def test_bad_rate():
    with pytest.raises(InputError, match="rate"):
        speak("hello", rate=20)


def test_unknown_voice():
    with pytest.raises(InputError, match="no voice"):
        speak("hello", voice="xx-nonexistent")


def test_unknown_mnemonic():
    with pytest.raises(KeyError):
        espeak_to_arpabet("Q#")
