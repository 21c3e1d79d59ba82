"""Sample sheets: the training set and the utterances to animate.

Both are tab-separated files with a header row. Relative paths in a sheet are
resolved against the folder that holds the sheet, so a sheet and its media can be
moved together.

Training sheet (``train.tsv``)
------------------------------
``clip``
    Identifier, ``^[A-Za-z0-9_.-]+$``, unique; names every output of the clip.
``video``
    Path of the training video (any container PyAV reads, with an audio track).
``transcript``
    What is said (plain words). Used for forced alignment with pocketsphinx.
``alignment``
    A Praat TextGrid with a ``phones`` tier, or a GRID ``.align`` word file.
    Where a row has both, the alignment is used and the transcript is kept only
    for reference.

Utterance sheet (``utterances.tsv``)
------------------------------------
``id``
    Identifier, same rule as ``clip``.
and per row exactly one way to give the speech:
``audio`` + ``transcript``
    forced alignment of the audio;
``audio`` + ``textgrid``
    phone timings from a TextGrid (e.g. Montreal Forced Aligner output);
``text``
    speech made by espeak-ng, its phone timings and audio kept. An optional ``voice``
    column names the espeak-ng voice of the line (default: the run's, ``utterances.voice``);
    a text the voice would spell out as character names, or with no word, is refused
    (:func:`lipsync.voices.check_speakable`).

Optional column ``video``: the real video of the utterance (the speaker saying it, starting
with the audio), shown beside the character in the preview. An utterance without one whose id
is a clip the evaluation holds out of training is shown beside that clip's video
(:func:`reference_videos`).

Command line: ``python -m lipsync.sheets grid FOLDER -o SHEET`` writes a training
sheet for a folder of GRID clips (``video/*.mpg`` and ``align/*.align``);
``python -m lipsync.sheets grid-utterances FOLDER -o SHEET`` an utterance sheet of every
10th clip (audio + transcript), the clips the evaluation holds out.
"""

import argparse
import csv
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from lipsync.errors import InputError

SAFE_ID = re.compile(r"^[A-Za-z0-9_.-]+$")


@dataclass(frozen=True)
class TrainingClip:
    """One row of the training sheet, paths resolved."""

    clip: str
    video: Path
    transcript: str | None = None
    alignment: Path | None = None


@dataclass(frozen=True)
class Utterance:
    """One row of the utterance sheet, paths resolved.

    ``kind`` is ``"transcript"``, ``"textgrid"`` or ``"text"``.
    """

    id: str
    kind: str
    audio: Path | None = None
    transcript: str | None = None
    textgrid: Path | None = None
    text: str | None = None
    video: Path | None = None
    voice: str | None = None  # espeak-ng voice of a ``text`` utterance


def _read_rows(path):
    path = Path(path)
    if not path.is_file():
        raise InputError("sheet not found", path)
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh, delimiter="\t")
        if reader.fieldnames is None:
            raise InputError("sheet is empty (no header row)", path)
        fields = [f.strip() for f in reader.fieldnames]
        rows = []
        for row in reader:
            rows.append({k.strip(): (v or "").strip() for k, v in row.items() if k is not None})
    if not rows:
        raise InputError("sheet has a header but no rows", path)
    return path, fields, rows


def check_id(value, path, line, column="clip"):
    """Raise :class:`InputError` unless ``value`` is a safe, non-empty identifier."""
    if not SAFE_ID.match(value or "") or value in (".", ".."):
        raise InputError(
            f"line {line}: {column} {value!r} is not a safe identifier "
            f"(letters, digits, '_', '.', '-' only; it names output files)",
            path,
        )


def _check_unique(ids, path, column):
    seen = {}
    for line, value in ids:
        if value in seen:
            raise InputError(
                f"line {line}: duplicate {column} {value!r} (first on line {seen[value]})", path
            )
        seen[value] = line


def _resolve(sheet, value, line, column, must_exist=True):
    p = Path(value)
    if not p.is_absolute():
        p = sheet.parent / p
    if must_exist and not p.is_file():
        raise InputError(f"line {line}: {column} file not found: {p}", sheet)
    return p


def read_training_sheet(path, check_files=True):
    """Read and validate a training sheet.

    Parameters
    ----------
    path : str or os.PathLike
        The TSV file.
    check_files : bool
        Also require every referenced file to exist.

    Returns
    -------
    list of TrainingClip
        In sheet order.

    Raises
    ------
    InputError
        Missing columns, unsafe or duplicate clip ids, a row with neither a
        transcript nor an alignment, or a missing file; the message names the
        sheet and the line.
    """
    path, fields, rows = _read_rows(path)
    for column in ("clip", "video"):
        if column not in fields:
            raise InputError(f"missing column {column!r} (columns: {', '.join(fields)})", path)
    if "transcript" not in fields and "alignment" not in fields:
        raise InputError("needs a 'transcript' or an 'alignment' column", path)
    clips = []
    for line, row in enumerate(rows, start=2):
        check_id(row["clip"], path, line)
        if not row["video"]:
            raise InputError(f"line {line}: empty video path", path)
        transcript = row.get("transcript") or None
        alignment = row.get("alignment") or None
        if transcript is None and alignment is None:
            raise InputError(f"line {line}: clip {row['clip']!r} has neither transcript nor alignment", path)
        clips.append(
            TrainingClip(
                clip=row["clip"],
                video=_resolve(path, row["video"], line, "video", check_files),
                transcript=transcript,
                alignment=None if alignment is None else _resolve(path, alignment, line, "alignment", check_files),
            )
        )
    _check_unique([(i + 2, c.clip) for i, c in enumerate(clips)], path, "clip")
    return clips


def read_utterance_sheet(path, check_files=True, voice="en-us"):
    """Read and validate an utterance sheet.

    Parameters
    ----------
    path : str or os.PathLike
        The TSV file.
    check_files : bool
        Also require every referenced file to exist.
    voice : str
        espeak-ng voice of the ``text`` rows whose ``voice`` column is empty.

    Returns
    -------
    list of Utterance
        ``voice`` set on the ``text`` rows, None on the others.

    Raises
    ------
    InputError
        Unsafe or duplicate ids, a row that gives no way (or two ways) to get
        the speech, an empty transcript or text, a voice on a row without text, a text
        its voice cannot say (:func:`lipsync.voices.check_speakable`), or a missing file.
    """
    from lipsync.voices import check_speakable

    path, fields, rows = _read_rows(path)
    if "id" not in fields:
        raise InputError(f"missing column 'id' (columns: {', '.join(fields)})", path)
    utterances = []
    for line, row in enumerate(rows, start=2):
        uid = row["id"]
        check_id(uid, path, line, column="id")
        audio, transcript = row.get("audio") or None, row.get("transcript") or None
        textgrid, text = row.get("textgrid") or None, row.get("text") or None
        kinds = []
        if audio and textgrid:
            kinds.append("textgrid")
        elif audio:
            kinds.append("transcript")
        if text:
            kinds.append("text")
        if len(kinds) != 1 or (textgrid and not audio):
            raise InputError(
                f"line {line}: utterance {uid!r} needs exactly one of audio+transcript, "
                f"audio+textgrid, or text",
                path,
            )
        kind = kinds[0]
        if kind == "transcript" and not transcript:
            raise InputError(f"line {line}: utterance {uid!r} has audio but an empty transcript", path)
        if row.get("voice") and kind != "text":
            raise InputError(f"line {line}: utterance {uid!r} has a voice but no text (voices speak text)", path)
        line_voice = (row.get("voice") or voice) if kind == "text" else None
        if kind == "text":
            try:
                check_speakable(text, line_voice)
            except InputError as exc:
                raise InputError(f"line {line}: utterance {uid!r}: {exc}", path) from None
        utterances.append(
            Utterance(
                id=uid,
                kind=kind,
                audio=None if not audio else _resolve(path, audio, line, "audio", check_files),
                transcript=transcript if kind == "transcript" else None,
                textgrid=None if not textgrid else _resolve(path, textgrid, line, "textgrid", check_files),
                text=text if kind == "text" else None,
                video=None if not row.get("video") else _resolve(path, row["video"], line, "video", check_files),
                voice=line_voice,
            )
        )
    _check_unique([(i + 2, u.id) for i, u in enumerate(utterances)], path, "id")
    return utterances


def reference_videos(utterances, clips, hold_out_every=10):
    """The real video to show beside each utterance's preview, where there is one.

    Parameters
    ----------
    utterances : iterable of Utterance
    clips : mapping of str to TrainingClip
        The training sheet, by clip id.
    hold_out_every : int
        The hold-out rule of :func:`lipsync.training.split_clips`.

    Returns
    -------
    dict of str to pathlib.Path
        Utterance id -> video: the sheet's ``video`` column, else, for an utterance whose id
        is a held-out training clip, that clip's video. Utterances with neither are left out.
    """
    from lipsync.training import split_clips

    held = set(split_clips(clips, hold_out_every)[1])
    videos = {}
    for utt in utterances:
        if utt.video is not None:
            videos[utt.id] = Path(utt.video)
        elif utt.id in held:
            videos[utt.id] = Path(clips[utt.id].video)
    return videos


def write_grid_sheet(folder, out, with_alignment=True, clips=None):
    """Write a training sheet for a folder of GRID clips.

    Parameters
    ----------
    folder : str or os.PathLike
        Holds ``video/<id>.mpg`` and ``align/<id>.align``.
    out : str or os.PathLike
        The sheet to write. Paths in it are absolute.
    with_alignment : bool
        Add the ``alignment`` column (the ``.align`` word times); the
        ``transcript`` column is always written.
    clips : int, optional
        Only the first ``clips`` clips in sorted order.

    Returns
    -------
    int
        Number of rows written.
    """
    from lipsync.alignment import grid_transcript
    from lipsync.atomic import write_text

    folder = Path(folder).resolve()
    videos = sorted((folder / "video").glob("*.mpg"))
    if not videos:
        raise InputError("no video/*.mpg files", folder)
    if clips is not None:
        videos = videos[:clips]
    header = ["clip", "video", "transcript"] + (["alignment"] if with_alignment else [])
    lines = ["\t".join(header)]
    for video in videos:
        align = folder / "align" / f"{video.stem}.align"
        if not align.is_file():
            raise InputError(f"no alignment for clip {video.stem}", align)
        row = [video.stem, str(video), grid_transcript(align)]
        if with_alignment:
            row.append(str(align))
        lines.append("\t".join(row))
    write_text(out, "\n".join(lines) + "\n")
    return len(videos)


def write_grid_utterances(folder, out, every=10):
    """Write an utterance sheet of GRID clips (audio from the video + transcript, the video).

    Parameters
    ----------
    folder : str or os.PathLike
        Holds ``video/<id>.mpg`` and ``align/<id>.align``.
    out : str or os.PathLike
        The sheet to write (absolute paths).
    every : int
        Take every ``every``-th clip in sorted order, starting with the first: with the
        default, exactly the clips the evaluation holds out of training.

    Returns
    -------
    int
        Number of rows written.
    """
    from lipsync.alignment import grid_transcript
    from lipsync.atomic import write_text

    folder = Path(folder).resolve()
    videos = sorted((folder / "video").glob("*.mpg"))[:: int(every)]
    if not videos:
        raise InputError("no video/*.mpg files", folder)
    lines = ["id\taudio\ttranscript\tvideo"]
    for video in videos:
        transcript = grid_transcript(folder / "align" / f"{video.stem}.align")
        lines.append(f"{video.stem}\t{video}\t{transcript}\t{video}")
    write_text(out, "\n".join(lines) + "\n")
    return len(videos)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m lipsync.sheets", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    grid = sub.add_parser("grid", help="write a training sheet for a folder of GRID clips")
    grid.add_argument("folder")
    grid.add_argument("-o", "--out", required=True)
    grid.add_argument("--clips", type=int, default=None, help="only the first N clips")
    grid.add_argument("--no-alignment", action="store_true", help="transcript only (pocketsphinx aligns)")
    utt = sub.add_parser("grid-utterances", help="write an utterance sheet of GRID clips (audio + transcript)")
    utt.add_argument("folder")
    utt.add_argument("-o", "--out", required=True)
    utt.add_argument("--every", type=int, default=10, help="every N-th clip (default: the held-out ones)")
    args = parser.parse_args(argv)
    if args.command == "grid":
        n = write_grid_sheet(args.folder, args.out, with_alignment=not args.no_alignment, clips=args.clips)
        print(f"wrote {n} clips to {args.out}")
    else:
        n = write_grid_utterances(args.folder, args.out, every=args.every)
        print(f"wrote {n} utterances to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
