"""lipsync.utterances: the three utterance inputs on real speech, and every documented error."""

from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from numpy.testing import assert_allclose

from lipsync.alignment import read_grid_align, read_textgrid
from lipsync.errors import InputError
from lipsync.sheets import Utterance, read_utterance_sheet
from lipsync.utterances import prepare_utterance, read_speech, write_alignment_files

CLIP = "bbaf2n"  # "bin blue at f two now"
TRANSCRIPT = "bin blue at f two now"


@pytest.fixture(scope="module")
def grid_speech(grid_dir):
    """The clip's audio at 44.1 kHz mono and its corpus word alignment."""
    from lipsync.audio import load_audio

    samples = load_audio(grid_dir / "video" / f"{CLIP}.mpg", sr=44100)
    words = [(s, e, w) for s, e, w in read_grid_align(grid_dir / "align" / f"{CLIP}.align") if w != "sil"]
    return samples, words


@pytest.fixture(scope="module")
def audio_files(grid_speech, tmp_path_factory):
    """The clip's audio as FLAC, MP3 and a 44.1 kHz stereo WAV."""
    samples, _ = grid_speech
    folder = tmp_path_factory.mktemp("audio")
    sf.write(folder / "speech.flac", samples, 44100)
    sf.write(folder / "speech.mp3", samples, 44100)
    sf.write(folder / "speech.wav", np.stack([samples, 0.5 * samples], axis=1), 44100)
    return folder


def _textgrid_text(intervals, xmax, tier="phones"):
    """A long-format TextGrid with one interval tier, written by hand (no checks)."""
    lines = ['File type = "ooTextFile"', 'Object class = "TextGrid"', "", "xmin = 0", f"xmax = {xmax}",
             "tiers? <exists>", "size = 1", "item []:", "    item [1]:", '        class = "IntervalTier"',
             f'        name = "{tier}"', "        xmin = 0", f"        xmax = {xmax}",
             f"        intervals: size = {len(intervals)}"]
    for i, (a, b, label) in enumerate(intervals, 1):
        lines += [f"        intervals [{i}]:", f"            xmin = {a}", f"            xmax = {b}",
                  f'            text = "{label}"']
    return "\n".join(lines) + "\n"


def _mfa_textgrid(path, duration):
    """An MFA-style TextGrid (words/phones, stress digits, sil/sp/spn) for 'bin blue ...'."""
    from praatio import textgrid

    words = [(0.0, 0.95, ""), (0.95, 1.18, "bin"), (1.18, 1.38, "blue"), (1.38, 1.45, "at"),
             (1.45, 1.62, "<unk>"), (1.62, 2.0, "")]
    phones = [(0.0, 0.95, "sil"), (0.95, 1.02, "B"), (1.02, 1.1, "IH1"), (1.1, 1.18, "N"),
              (1.18, 1.25, "B"), (1.25, 1.3, "L"), (1.3, 1.36, "UW1"), (1.36, 1.38, "sp"),
              (1.38, 1.42, "AE1"), (1.42, 1.45, "T"), (1.45, 1.62, "spn"), (1.62, 2.0, "")]
    tg = textgrid.Textgrid(0.0, duration)
    tg.addTier(textgrid.IntervalTier("words", [w for w in words if w[2]], 0.0, duration))
    tg.addTier(textgrid.IntervalTier("phones", [p for p in phones if p[2]], 0.0, duration))
    tg.save(str(path), format="long_textgrid", includeBlankSpaces=True)
    return path


# ------------------------------------------------------------------ transcript


@pytest.mark.parametrize("name", ["speech.flac", "speech.mp3", "speech.wav"])
def test_transcript_any_format(audio_files, grid_speech, tmp_path, name):
    samples, ref_words = grid_speech
    out = tmp_path / "u1.wav"
    alignment = prepare_utterance(Utterance("u1", "transcript", audio=audio_files / name,
                                            transcript="Bin blue, at F two now."), out)
    assert [w for _, _, w in alignment.words] == TRANSCRIPT.split()
    # word times agree with the corpus alignment (pocketsphinx: ~20 ms median on GRID)
    starts = np.array([s for s, _, _ in alignment.words])
    assert np.median(np.abs(starts - [s for s, _, _ in ref_words])) < 0.05
    assert alignment.source == "u1"
    assert alignment.phones[0][0] == 0.0 and alignment.phones[-1][1] == alignment.duration
    info = sf.info(out)
    assert (info.samplerate, info.channels, info.subtype) == (44100, 1, "PCM_16")
    assert_allclose(info.duration, samples.shape[0] / 44100, atol=0.03)
    assert_allclose(alignment.duration, info.duration, atol=0.03)


def test_transcript_keeps_audio(audio_files, tmp_path):
    expected, rate = read_speech(audio_files / "speech.flac")
    out = tmp_path / "u1.wav"
    prepare_utterance(Utterance("u1", "transcript", audio=audio_files / "speech.flac", transcript=TRANSCRIPT), out)
    written, written_rate = sf.read(out, dtype="float32")
    assert written_rate == rate == 44100
    assert_allclose(written, expected, atol=1.0 / 32767)


def test_transcript_empty(audio_files, tmp_path):
    out = tmp_path / "u2.wav"
    with pytest.raises(InputError, match=r"^utterance 'u2': .*transcript.*empty"):
        prepare_utterance(Utterance("u2", "transcript", audio=audio_files / "speech.flac", transcript=" ... "), out)
    assert not out.exists()


def test_unreadable_audio(tmp_path):
    bad = tmp_path / "broken.wav"
    bad.write_bytes(b"RIFF not really a wave file" * 10)
    out = tmp_path / "u3.wav"
    with pytest.raises(InputError, match=r"^utterance 'u3': .*broken\.wav: "):
        prepare_utterance(Utterance("u3", "transcript", audio=bad, transcript=TRANSCRIPT), out)
    assert not out.exists()


def test_transcript_not_in_dictionary(audio_files, tmp_path):
    with pytest.raises(InputError, match=r"^utterance 'u4': .*not in the pronunciation dictionary"):
        prepare_utterance(Utterance("u4", "transcript", audio=audio_files / "speech.flac",
                                    transcript="bin blue zzqxv"), tmp_path / "u4.wav")


# ------------------------------------------------------------------ TextGrid


def test_textgrid_mfa_style(audio_files, tmp_path):
    grid = _mfa_textgrid(tmp_path / "u5.TextGrid", duration=2.0)
    out = tmp_path / "u5.wav"
    alignment = prepare_utterance(Utterance("u5", "textgrid", audio=audio_files / "speech.wav", textgrid=grid), out)
    labels = [p for _, _, p in alignment.phones]
    assert labels == ["sil", "b", "ih", "n", "b", "l", "uw", "sil", "ae", "t", "sil"]
    assert [w for _, _, w in alignment.words] == ["bin", "blue", "at"]  # <unk> is not a word
    # the audio (2.978 s) is longer than the TextGrid: the alignment follows the audio
    info = sf.info(out)
    assert_allclose(alignment.duration, info.duration, atol=1e-6)
    assert alignment.phones[-1] == (1.45, alignment.duration, "sil")
    assert (info.samplerate, info.channels) == (44100, 1)


def test_textgrid_audio_shorter_than_alignment(audio_files, tmp_path):
    out = tmp_path / "u6.wav"
    grid = _mfa_textgrid(tmp_path / "u6.TextGrid", duration=3.2)  # audio: 2.978 s
    with pytest.raises(InputError, match=r"^utterance 'u6': .*shorter than its alignment"):
        prepare_utterance(Utterance("u6", "textgrid", audio=audio_files / "speech.wav", textgrid=grid), out)
    assert not out.exists()


def test_textgrid_audio_shorter_within_one_frame(audio_files, tmp_path):
    grid = _mfa_textgrid(tmp_path / "u7.TextGrid", duration=3.0)  # 22 ms over the audio
    alignment = prepare_utterance(Utterance("u7", "textgrid", audio=audio_files / "speech.wav", textgrid=grid),
                                  tmp_path / "u7.wav")
    assert alignment.duration == 3.0
    with pytest.raises(InputError, match="shorter than its alignment"):
        prepare_utterance(Utterance("u7", "textgrid", audio=audio_files / "speech.wav", textgrid=grid),
                          tmp_path / "u7b.wav", tolerance=0.01)


@pytest.mark.parametrize(
    ("case", "intervals", "tier", "message"),
    [
        ("unknown", [(0, 1, "sil"), (1, 2, "B"), (2, 3, "QX1")], "phones", "unknown phone symbol 'QX1'"),
        ("overlap", [(0, 1.2, "B"), (1, 2, "IH1"), (2, 3, "N")], "phones", "overlap"),
        ("negative", [(0, 1, "B"), (1, 0.5, "IH1"), (1, 3, "N")], "phones", "cannot occur after its end"),
        ("no_phones_tier", [(0, 1, ""), (1, 2, "bin"), (2, 3, "")], "words", "no 'phones' tier"),
    ],
)
def test_textgrid_errors(audio_files, tmp_path, case, intervals, tier, message):
    grid = tmp_path / f"{case}.TextGrid"
    grid.write_text(_textgrid_text(intervals, 3.0, tier))
    out = tmp_path / f"{case}.wav"
    with pytest.raises(InputError, match=rf"^utterance '{case}': .*{case}\.TextGrid: .*{message}"):
        prepare_utterance(Utterance(case, "textgrid", audio=audio_files / "speech.wav", textgrid=grid), out)
    assert not out.exists()


# ------------------------------------------------------------------ text


def test_text_tts(tmp_path):
    out = tmp_path / "hello.wav"
    alignment = prepare_utterance(Utterance("hello", "text", text="Bin blue at F two now."), out)
    assert [w.lower().strip(".") for _, _, w in alignment.words] == TRANSCRIPT.split()
    labels = [p for _, _, p in alignment.phones]
    assert labels[:4] == ["sil", "b", "ih", "n"] and "uw" in labels
    info = sf.info(out)
    assert (info.samplerate, info.channels) == (22050, 1)
    assert_allclose(alignment.duration, info.duration, atol=1e-4)


def test_text_empty(tmp_path):
    with pytest.raises(InputError, match=r"^utterance 'blank': .*empty"):
        prepare_utterance(Utterance("blank", "text", text="   "), tmp_path / "blank.wav")


# ------------------------------------------------------------------ ids (through the sheet)


def test_unsafe_id_in_sheet(tmp_path):
    sheet = tmp_path / "utterances.tsv"
    sheet.write_text("id\ttext\n../evil\thello there\n")
    with pytest.raises(InputError, match=r"id '\.\./evil' is not a safe identifier"):
        read_utterance_sheet(sheet)


def test_duplicate_id_in_sheet(tmp_path):
    sheet = tmp_path / "utterances.tsv"
    sheet.write_text("id\ttext\nline1\thello there\nline1\tgood bye\n")
    with pytest.raises(InputError, match=r"duplicate id 'line1'"):
        read_utterance_sheet(sheet)


def test_sheet_rows_prepare(audio_files, tmp_path):
    grid = _mfa_textgrid(tmp_path / "tg.TextGrid", duration=2.5)
    sheet = tmp_path / "utterances.tsv"
    sheet.write_text("id\taudio\ttranscript\ttextgrid\ttext\n"
                     f"a\t{audio_files / 'speech.mp3'}\t{TRANSCRIPT}\t\t\n"
                     f"b\t{audio_files / 'speech.flac'}\t\ttg.TextGrid\t\n"
                     "c\t\t\t\tbin blue\n")
    kinds = []
    for utt in read_utterance_sheet(sheet):
        alignment = prepare_utterance(utt, tmp_path / "out" / f"{utt.id}.wav")
        kinds.append((utt.id, utt.kind, alignment.source))
        assert (tmp_path / "out" / f"{utt.id}.wav").is_file()
    assert kinds == [("a", "transcript", "a"), ("b", "textgrid", "b"), ("c", "text", "c")]


# ------------------------------------------------------------------ alignment files


def test_write_alignment_files_round_trip(audio_files, tmp_path):
    grid = _mfa_textgrid(tmp_path / "in.TextGrid", duration=2.0)
    alignment = prepare_utterance(Utterance("rt", "textgrid", audio=audio_files / "speech.wav", textgrid=grid),
                                  tmp_path / "rt.wav")
    labels = write_alignment_files(alignment, tmp_path / "rt.TextGrid", tmp_path / "rt.labels.tsv", fps=25)
    again = read_textgrid(tmp_path / "rt.TextGrid")
    assert again.words == alignment.words
    assert [p for _, _, p in again.phones] == [p for _, _, p in alignment.phones]
    assert_allclose(np.array([(s, e) for s, e, _ in again.phones]), alignment.phone_times, atol=1e-9)
    rows = Path(tmp_path / "rt.labels.tsv").read_text().splitlines()
    assert rows[0] == "frame\ttime\tphone"
    assert len(rows) - 1 == len(labels) == int(np.ceil(alignment.duration * 25))
    # frame 25 is at 1.00 s: silence before "bin" (0.95 s); frame 24 at 0.96 s is "b"
    assert rows[1 + 23].split("\t") == ["23", "0.9200", "sil"]
    assert rows[1 + 24].split("\t") == ["24", "0.9600", "b"]


# ------------------------------------------------------------------ any common audio format


@pytest.fixture(scope="module")
def spoken_lines():
    """Four espeak-ng lines (speech unlike the recordings the model was trained on) and their
    transcripts; at 8 kHz, before narrowband audio was searched without pruning, most of
    them found no alignment."""
    from lipsync.demo.sentences import NOVEL
    from lipsync.tts import speak

    return [(speak(text), text) for text in NOVEL[:4]]


@pytest.mark.parametrize("rate", [8000, 11025, 16000, 22050, 44100, 48000])
@pytest.mark.parametrize(("subtype", "channels"), [("PCM_16", 1), ("PCM_24", 2), ("FLOAT", 1)])
def test_speech_at_any_common_rate_and_format_aligns(spoken_lines, tmp_path, rate, subtype, channels):
    from lipsync.audio import resample

    for k, (speech, text) in enumerate(spoken_lines):
        if rate not in (8000, 44100) and k:  # every line at 8 and 44.1 kHz, the first at the others
            continue
        x = resample(speech.samples, speech.sample_rate, rate)
        path = tmp_path / f"line{k}_{rate}_{subtype}.wav"
        sf.write(path, x if channels == 1 else np.stack([x, 0.5 * x], axis=1), rate, subtype=subtype)
        alignment = prepare_utterance(Utterance(f"l{k}", "transcript", audio=path, transcript=text), tmp_path / "o.wav")
        truth = np.array([s for s, _, _ in speech.words])
        starts = np.array([s for s, _, _ in alignment.words])
        assert len(starts) == len(truth), (rate, subtype, k)
        # within a few frames of espeak-ng's own word times
        assert np.median(np.abs(starts - truth)) < 0.06, (rate, subtype, k)


def test_narrowband_audio_is_told_apart(spoken_lines, grid_speech):
    from lipsync.alignment import is_narrowband
    from lipsync.audio import resample

    speech, _ = spoken_lines[0]
    at_16k = resample(speech.samples, speech.sample_rate, 16000)
    assert is_narrowband(resample(resample(at_16k, 16000, 8000), 8000, 16000))
    assert is_narrowband(resample(resample(at_16k, 16000, 11025), 11025, 16000))
    assert not is_narrowband(at_16k)
    assert not is_narrowband(resample(grid_speech[0], 44100, 16000))


def test_silent_audio_is_named_as_the_cause(tmp_path):
    path = tmp_path / "silence.wav"
    sf.write(path, np.zeros(16000), 16000)
    with pytest.raises(InputError, match="'quiet': .*silence.wav: the audio is silent \\(digital silence\\)"):
        prepare_utterance(Utterance("quiet", "transcript", audio=path, transcript="hello there"), tmp_path / "o.wav")
    sf.write(path, 1e-4 * np.random.default_rng(0).standard_normal(16000), 16000)
    with pytest.raises(InputError, match="the audio is silent \\(peak level -[0-9]+ dBFS\\)"):
        prepare_utterance(Utterance("quiet", "transcript", audio=path, transcript="hello there"), tmp_path / "o.wav")
