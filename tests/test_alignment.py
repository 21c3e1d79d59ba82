"""lipsync.alignment and lipsync.arpabet: forced alignment on GRID, .align and TextGrid files."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from lipsync.alignment import (
    Alignment,
    align_grid,
    align_transcript,
    frame_labels,
    grid_transcript,
    read_grid_align,
    read_textgrid,
    write_textgrid,
)
from lipsync.arpabet import ARPABET, PHONES, normalize_phone
from lipsync.audio import load_audio
from lipsync.errors import InputError

CLIPS = ("bbaf2n", "lgir8n", "sbit4p")


@pytest.fixture(scope="module")
def grid_clips(grid_dir):
    """{clip: (audio, .align path, align_transcript result)} for three GRID clips."""
    out = {}
    for clip in CLIPS:
        audio = load_audio(grid_dir / "video" / f"{clip}.mpg")
        align = grid_dir / "align" / f"{clip}.align"
        out[clip] = (audio, align, align_transcript(audio, grid_transcript(align), source=clip))
    return out


def _assert_tiles(alignment):
    phones = alignment.phones
    assert phones[0][0] == 0.0 and phones[-1][1] == alignment.duration
    assert all(a[1] == b[0] for a, b in zip(phones[:-1], phones[1:]))
    assert all(s < e for s, e, _ in phones)
    assert {p for _, _, p in phones} <= set(PHONES)


def test_phone_set():
    assert len(ARPABET) == 39 and len(set(PHONES)) == 40 and PHONES[-1] == "sil"
    assert all(p == p.lower() for p in PHONES)


@pytest.mark.parametrize(
    ("symbol", "phone"),
    [("AH0", "ah"), ("ey1", "ey"), ("ER2", "er"), ("CH", "ch"), ("SIL", "sil"), ("sp", "sil"),
     ("spn", "sil"), ("", "sil"), ("<sil>", "sil"), ("+NSN+", "sil"), ("zh", "zh")],
)  # fmt: skip
def test_normalize_phone(symbol, phone):
    assert normalize_phone(symbol) == phone


@pytest.mark.parametrize("symbol", ["XX", "AH3", "sil1", "a", "ahh"])
def test_unknown_phone_symbol(symbol):
    with pytest.raises(InputError, match="unknown phone symbol") as err:
        normalize_phone(symbol, source="clip7")
    assert "clip7" in str(err.value)


def test_read_grid_align(grid_dir):
    rows = read_grid_align(grid_dir / "align" / "bbaf2n.align")
    assert rows[0] == (0.0, 0.95, "sil") and rows[1] == (0.95, 1.18, "bin")
    assert rows[-1] == (2.12, 2.98, "sil")
    assert grid_transcript(grid_dir / "align" / "bbaf2n.align") == "bin blue at f two now"


def test_align_transcript_word_boundaries(grid_clips):
    for clip, (audio, align, result) in grid_clips.items():
        ref = [r for r in read_grid_align(align) if r[2] not in ("sil", "sp")]
        assert [w for _, _, w in result.words] == [w for _, _, w in ref]
        diffs = np.abs([[a[0] - r[0], a[1] - r[1]] for a, r in zip(result.words, ref)])
        assert np.median(diffs) <= 0.060, (clip, diffs)
        assert_allclose(result.duration, audio.shape[0] / 16000)
        assert result.source == clip


def test_align_transcript_phones(grid_clips):
    _, _, result = grid_clips["bbaf2n"]
    _assert_tiles(result)
    for start, end, word in result.words:
        inside = [p for s, e, p in result.phones if s >= start - 1e-9 and e <= end + 1e-9]
        expected = {"bin": ["b", "ih", "n"], "blue": ["b", "l", "uw"], "at": ["ae", "t"],
                    "f": ["eh", "f"], "two": ["t", "uw"], "now": ["n", "aw"]}[word]  # fmt: skip
        assert inside == expected
    # frame-step boundaries
    times = np.array([s for s, _, _ in result.phones[1:]])
    assert_allclose(times * 100, np.round(times * 100), atol=1e-6)
    for _, _, other in grid_clips.values():
        _assert_tiles(other)


def test_align_transcript_is_reproducible(grid_dir, grid_clips):
    from lipsync.alignment import _decoder

    audio, align, first = grid_clips["bbaf2n"]
    again = align_transcript(audio, grid_transcript(align).upper() + ".", source="bbaf2n")
    assert again == first
    # a clip aligned after others gives what a fresh decoder gives (this clip differed
    # by 70 ms at its first word when the decoder's feature state was not reset)
    video, align = grid_dir / "video" / "pbav2n.mpg", grid_dir / "align" / "pbav2n.align"
    after_others = align_transcript(video, grid_transcript(align))
    _decoder.cache_clear()
    assert align_transcript(video, grid_transcript(align)) == after_others


def test_align_transcript_accepts_other_rates_and_paths(grid_dir, grid_clips):
    audio, align, result = grid_clips["bbaf2n"]
    from lipsync.audio import resample

    at_8k = align_transcript(resample(audio, 16000, 8000), grid_transcript(align), sr=8000)
    assert [w for _, _, w in at_8k.words] == [w for _, _, w in result.words]
    starts = np.array([[w[0], w[1]] for w in at_8k.words])
    assert np.median(np.abs(starts - [[w[0], w[1]] for w in result.words])) <= 0.02
    from_path = align_transcript(grid_dir / "video" / "bbaf2n.mpg", grid_transcript(align))
    assert from_path.phones == result.phones
    assert from_path.source.endswith("bbaf2n.mpg")


def test_align_grid(grid_clips):
    audio, align, from_transcript = grid_clips["lgir8n"]
    result = align_grid(align, audio, source="lgir8n")
    ref = [r for r in read_grid_align(align) if r[2] not in ("sil", "sp")]
    assert result.words == [(s, min(e, result.duration), w) for s, e, w in ref]
    _assert_tiles(result)
    speech = [p for _, _, p in result.phones if p != "sil"]
    assert speech == [p for _, _, p in from_transcript.phones if p != "sil"]
    for start, end, _ in result.words:
        assert any(abs(s - start) < 1e-9 for s, _, _ in result.phones)
        assert any(abs(e - end) < 1e-9 for _, e, _ in result.phones)


def test_textgrid_round_trip(grid_clips, tmp_path):
    _, _, result = grid_clips["sbit4p"]
    path = tmp_path / "out" / "sbit4p.TextGrid"
    write_textgrid(result, path)
    back = read_textgrid(path)
    assert back.words == result.words and back.phones == result.phones
    assert back.duration == result.duration
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]


MFA_TEXTGRID = """File type = "ooTextFile"
Object class = "TextGrid"

xmin = 0
xmax = 1.0
tiers? <exists>
size = 2
item []:
    item [1]:
        class = "IntervalTier"
        name = "Words"
        xmin = 0
        xmax = 1.0
        intervals: size = 3
        intervals [1]:
            xmin = 0
            xmax = 0.2
            text = ""
        intervals [2]:
            xmin = 0.2
            xmax = 0.6
            text = "chat"
        intervals [3]:
            xmin = 0.6
            xmax = 1.0
            text = ""
    item [2]:
        class = "IntervalTier"
        name = "Phones"
        xmin = 0
        xmax = 1.0
        intervals: size = 6
        intervals [1]:
            xmin = 0
            xmax = 0.2
            text = ""
        intervals [2]:
            xmin = 0.2
            xmax = 0.3
            text = "CH"
        intervals [3]:
            xmin = 0.3
            xmax = 0.5
            text = "AE1"
        intervals [4]:
            xmin = 0.5
            xmax = 0.6
            text = "T"
        intervals [5]:
            xmin = 0.6
            xmax = 0.8
            text = "sp"
        intervals [6]:
            xmin = 0.8
            xmax = 1.0
            text = "spn"
"""


def test_read_mfa_style_textgrid(tmp_path):
    path = tmp_path / "mfa.TextGrid"
    path.write_text(MFA_TEXTGRID)
    result = read_textgrid(path)
    assert result.words == [(0.2, 0.6, "chat")]
    assert result.phones == [(0.0, 0.2, "sil"), (0.2, 0.3, "ch"), (0.3, 0.5, "ae"),
                             (0.5, 0.6, "t"), (0.6, 1.0, "sil")]  # fmt: skip
    assert result.duration == 1.0


def test_textgrid_without_phones_tier(tmp_path):
    path = tmp_path / "words_only.TextGrid"
    path.write_text(MFA_TEXTGRID.replace('name = "Phones"', 'name = "syllables"'))
    with pytest.raises(InputError, match="no 'phones' tier") as err:
        read_textgrid(path)
    assert "words_only.TextGrid" in str(err.value)


def test_textgrid_with_unknown_phone(tmp_path):
    path = tmp_path / "bad_phone.TextGrid"
    path.write_text(MFA_TEXTGRID.replace('"AE1"', '"QQ"'))
    with pytest.raises(InputError, match="unknown phone symbol 'QQ'") as err:
        read_textgrid(path)
    assert "bad_phone.TextGrid" in str(err.value)


def test_frame_labels():
    a = Alignment([(0.1, 0.3, "hi")], [(0.1, 0.2, "hh"), (0.2, 0.3, "ay")], 0.5, source="u1")
    assert a.phones == [(0.0, 0.1, "sil"), (0.1, 0.2, "hh"), (0.2, 0.3, "ay"), (0.3, 0.5, "sil")]
    times = np.array([-0.1, 0.0, 0.1, 0.15, 0.2, 0.29, 0.3, 0.49, 0.5, 2.0])
    expected = ["sil", "sil", "hh", "hh", "ay", "ay", "sil", "sil", "sil", "sil"]
    assert_array_equal(frame_labels(a, times), expected)


def test_frame_labels_match_interval_lookup(grid_clips):
    _, _, result = grid_clips["bbaf2n"]
    times = np.random.default_rng(0).uniform(-0.5, 3.5, 500)
    expected = [next((p for s, e, p in result.phones if s <= t < e), "sil") for t in times]
    assert_array_equal(frame_labels(result, times), expected)
    assert frame_labels(result, np.arange(75) / 25).shape == (75,)


def test_missing_audio_file(tmp_path):
    with pytest.raises(InputError, match="no such file") as err:
        align_transcript(tmp_path / "gone.wav", "bin blue")
    assert "gone.wav" in str(err.value)


def test_word_not_in_dictionary(grid_clips):
    audio, _, _ = grid_clips["bbaf2n"]
    with pytest.raises(InputError, match="zyxqvb") as err:
        align_transcript(audio, "bin blue zyxqvb f two now", source="bbaf2n")
    assert "bbaf2n" in str(err.value) and "dictionary" in str(err.value)


@pytest.mark.parametrize("transcript", ["", "   ", " ,. !"])
def test_empty_transcript(grid_clips, transcript):
    audio, _, _ = grid_clips["bbaf2n"]
    with pytest.raises(InputError, match="transcript is empty") as err:
        align_transcript(audio, transcript, source="bbaf2n")
    assert "bbaf2n" in str(err.value)


def test_overlapping_intervals():
    with pytest.raises(InputError, match="must not overlap") as err:
        Alignment([], [(0.0, 0.3, "b"), (0.2, 0.4, "ih")], 1.0, source="utt3")
    assert str(err.value).startswith("utt3:")
    with pytest.raises(InputError, match="must not overlap"):
        Alignment([(0.5, 0.9, "b"), (0.1, 0.3, "a")], [], 1.0, source="utt3")


def test_negative_length_interval():
    with pytest.raises(InputError, match="negative or zero length") as err:
        Alignment([], [(0.0, 0.3, "b"), (0.5, 0.4, "ih")], 1.0, source="utt4")
    assert "utt4" in str(err.value)


def test_interval_beyond_duration():
    with pytest.raises(InputError, match="outside the utterance"):
        Alignment([], [(0.0, 1.3, "b")], 1.0, source="utt5")


def test_malformed_align_file(tmp_path):
    path = tmp_path / "bad.align"
    path.write_text("0 23750 sil\n23750 bin\n")
    with pytest.raises(InputError, match="line 2") as err:
        read_grid_align(path)
    assert "bad.align" in str(err.value)


def test_transcript_that_does_not_fit_the_audio(grid_clips):
    audio, _, _ = grid_clips["bbaf2n"]
    with pytest.raises(InputError, match="could not align the transcript") as err:
        align_transcript(audio[:16000], "bin blue at f two now " * 8, source="bbaf2n")
    assert "bbaf2n" in str(err.value)
    # the decoder is still usable afterwards
    assert align_transcript(audio, "bin blue at f two now") == grid_clips["bbaf2n"][2]


def test_unreadable_textgrid(tmp_path):
    path = tmp_path / "garbage.TextGrid"
    path.write_text("hello\nnot a textgrid\n")
    with pytest.raises(InputError, match="not a readable TextGrid") as err:
        read_textgrid(path)
    assert "garbage.TextGrid" in str(err.value)
    with pytest.raises(InputError, match="no such file"):
        read_textgrid(tmp_path / "missing.TextGrid")
