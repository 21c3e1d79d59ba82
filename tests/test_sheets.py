"""Training and utterance sheets: parsing, path resolution, and one test per error."""

from pathlib import Path

import pytest

from lipsync.errors import InputError
from lipsync.alignment import grid_transcript
from lipsync.sheets import (
    TrainingClip,
    read_training_sheet,
    read_utterance_sheet,
    reference_videos,
    write_grid_sheet,
    write_grid_utterances,
)


def _write(path, rows):
    path.write_text("\n".join("\t".join(r) for r in rows) + "\n")
    return path


@pytest.fixture
def media(tmp_path):
    (tmp_path / "a.mp4").write_bytes(b"x")
    (tmp_path / "b.wav").write_bytes(b"x")
    (tmp_path / "b.TextGrid").write_text("x")
    return tmp_path


def test_training_sheet_resolves_relative_paths(media):
    sheet = _write(media / "train.tsv", [["clip", "video", "transcript"], ["c1", "a.mp4", "hello world"]])
    (clip,) = read_training_sheet(sheet)
    assert clip.clip == "c1"
    assert clip.video == media / "a.mp4"
    assert clip.transcript == "hello world"
    assert clip.alignment is None


@pytest.mark.parametrize("bad", ["../x", "a b", "", "..", "x/y"])
def test_training_sheet_rejects_unsafe_clip_id(media, bad):
    sheet = _write(media / "train.tsv", [["clip", "video", "transcript"], [bad, "a.mp4", "hi"]])
    with pytest.raises(InputError, match="not a safe identifier") as err:
        read_training_sheet(sheet)
    assert str(sheet) in str(err.value)


def test_training_sheet_rejects_duplicate_clip(media):
    sheet = _write(
        media / "train.tsv",
        [["clip", "video", "transcript"], ["c1", "a.mp4", "hi"], ["c1", "a.mp4", "ho"]],
    )
    with pytest.raises(InputError, match="line 3: duplicate clip 'c1' \\(first on line 2\\)"):
        read_training_sheet(sheet)


def test_training_sheet_rejects_missing_video(media):
    sheet = _write(media / "train.tsv", [["clip", "video", "transcript"], ["c1", "nope.mp4", "hi"]])
    with pytest.raises(InputError, match="video file not found: .*nope.mp4"):
        read_training_sheet(sheet)


def test_training_sheet_rejects_missing_sheet(tmp_path):
    with pytest.raises(InputError, match="sheet not found"):
        read_training_sheet(tmp_path / "absent.tsv")


def test_training_sheet_needs_transcript_or_alignment(media):
    sheet = _write(media / "train.tsv", [["clip", "video", "transcript"], ["c1", "a.mp4", ""]])
    with pytest.raises(InputError, match="neither transcript nor alignment"):
        read_training_sheet(sheet)


def test_training_sheet_rejects_missing_column(media):
    sheet = _write(media / "train.tsv", [["clip", "transcript"], ["c1", "hi"]])
    with pytest.raises(InputError, match="missing column 'video'"):
        read_training_sheet(sheet)


def test_utterance_sheet_kinds(media):
    sheet = _write(
        media / "utt.tsv",
        [
            ["id", "audio", "transcript", "textgrid", "text"],
            ["u1", "b.wav", "hello", "", ""],
            ["u2", "b.wav", "", "b.TextGrid", ""],
            ["u3", "", "", "", "some words"],
        ],
    )
    u1, u2, u3 = read_utterance_sheet(sheet)
    assert (u1.kind, u2.kind, u3.kind) == ("transcript", "textgrid", "text")
    assert u2.textgrid == media / "b.TextGrid"
    assert u3.text == "some words" and u3.audio is None


def test_utterance_sheet_video_column(media):
    sheet = _write(media / "utt.tsv", [["id", "audio", "transcript", "video"], ["u1", "b.wav", "hi", "a.mp4"],
                                       ["u2", "b.wav", "ho", ""]])
    u1, u2 = read_utterance_sheet(sheet)
    assert u1.video == media / "a.mp4" and u2.video is None


def test_utterance_sheet_rejects_missing_video(media):
    sheet = _write(media / "utt.tsv", [["id", "text", "video"], ["u1", "hi", "gone.mp4"]])
    with pytest.raises(InputError, match="line 2: video file not found"):
        read_utterance_sheet(sheet)


def test_reference_videos(media):
    clips = {c: TrainingClip(clip=c, video=media / f"{c}.mpg", transcript="x") for c in ("c0", "c1", "c2", "c3")}
    sheet = _write(media / "utt.tsv", [["id", "text", "video"], ["c0", "hi", ""], ["c1", "ho", ""],
                                       ["c2", "ha", "a.mp4"], ["new", "he", ""]])
    # every 2nd clip in sorted order is held out: c0 and c2; c2's own video column wins
    assert reference_videos(read_utterance_sheet(sheet), clips, hold_out_every=2) == {
        "c0": media / "c0.mpg", "c2": media / "a.mp4"}


def test_grid_utterances_are_the_held_out_clips_with_their_video(grid_dir, tmp_path):
    out = tmp_path / "utt.tsv"
    n = write_grid_utterances(grid_dir, out, every=50)
    utterances = read_utterance_sheet(out)
    videos = sorted((grid_dir / "video").glob("*.mpg"))
    assert n == len(utterances) == len(videos[::50])
    assert [u.id for u in utterances] == [v.stem for v in videos[::50]]
    assert all(u.audio == u.video == v.resolve() for u, v in zip(utterances, videos[::50]))


def test_utterance_sheet_rejects_two_kinds(media):
    sheet = _write(media / "utt.tsv", [["id", "audio", "transcript", "text"], ["u1", "b.wav", "hi", "hi"]])
    with pytest.raises(InputError, match="exactly one of"):
        read_utterance_sheet(sheet)


def test_utterance_sheet_rejects_empty_transcript(media):
    sheet = _write(media / "utt.tsv", [["id", "audio", "transcript"], ["u1", "b.wav", ""]])
    with pytest.raises(InputError, match="empty transcript"):
        read_utterance_sheet(sheet)


def test_utterance_sheet_rejects_unsafe_and_duplicate_ids(media):
    unsafe = _write(media / "u1.tsv", [["id", "text"], ["../evil", "hi"]])
    with pytest.raises(InputError, match="id '../evil' is not a safe identifier"):
        read_utterance_sheet(unsafe)
    dup = _write(media / "u2.tsv", [["id", "text"], ["a", "hi"], ["a", "ho"]])
    with pytest.raises(InputError, match="duplicate id 'a'"):
        read_utterance_sheet(dup)


def test_grid_sheet(grid_dir, tmp_path):
    out = tmp_path / "grid.tsv"
    assert write_grid_sheet(grid_dir, out, clips=3) == 3
    clips = read_training_sheet(out)
    assert [c.clip for c in clips] == sorted(p.stem for p in (grid_dir / "video").glob("*.mpg"))[:3]
    assert clips[0].transcript == grid_transcript(grid_dir / "align" / f"{clips[0].clip}.align")
    assert "sil" not in clips[0].transcript.split()
    assert len(clips[0].transcript.split()) == 6
    assert clips[0].alignment.suffix == ".align"
