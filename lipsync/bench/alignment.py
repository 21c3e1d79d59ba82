"""Forced-alignment accuracy and speed on GRID: ``python -m lipsync.bench alignment``.

Every clip of the GRID folder is aligned with :func:`lipsync.alignment.align_transcript`
to the words of its ``.align`` file (silences dropped); the start and end of every word
are compared with the ``.align`` times (the corpus' own HTK alignment, not hand labels).

Options: ``--data DIR`` (default: the shared GRID s1 folder or ``$LIPSYNC_DATA/grid_s1``),
``--jobs N`` worker processes (default 2), ``--limit N`` first N clips only.
"""

import argparse
import time
from pathlib import Path

import numpy as np

from lipsync.bench import data_dir
from lipsync.workers import process_map


def _clip(args):
    """Align one clip; (clip id, word-boundary differences in s (n, 2), audio s, align s, error)."""
    from lipsync.alignment import align_transcript, is_silence_word, read_grid_align
    from lipsync.audio import load_audio
    from lipsync.errors import InputError

    clip, video, align = args
    ref = [(s, e, w) for s, e, w in read_grid_align(align) if not is_silence_word(w)]
    audio = load_audio(video)
    t0 = time.perf_counter()
    try:
        result = align_transcript(audio, " ".join(w for _, _, w in ref), source=clip)
    except InputError as exc:
        return clip, None, audio.shape[0] / 16000, time.perf_counter() - t0, str(exc)
    elapsed = time.perf_counter() - t0
    if [w for _, _, w in result.words] != [w for _, _, w in ref]:
        return clip, None, audio.shape[0] / 16000, elapsed, "word sequence differs"
    diffs = np.array([(a[0] - r[0], a[1] - r[1]) for a, r in zip(result.words, ref)])
    return clip, diffs, audio.shape[0] / 16000, elapsed, None


def main(argv=()):
    parser = argparse.ArgumentParser(prog="python -m lipsync.bench alignment")
    parser.add_argument("--data", type=Path, default=data_dir("grid_s1"))
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--limit", type=int, default=None)
    args = parser.parse_args(list(argv))

    aligns = sorted((args.data / "align").glob("*.align"))[: args.limit]
    tasks = [(p.stem, args.data / "video" / f"{p.stem}.mpg", p) for p in aligns]
    if not tasks:
        raise SystemExit(f"no .align files under {args.data / 'align'}")
    wall = time.perf_counter()
    if args.jobs > 1:
        results = process_map(_clip, [(t,) for t in tasks], args.jobs, describe=lambda i: f"aligning {tasks[i][0]}")
    else:
        results = [_clip(t) for t in tasks]
    wall = time.perf_counter() - wall

    ok = [r for r in results if r[1] is not None]
    failures = {r[0]: r[4] for r in results if r[1] is None}
    diffs = np.concatenate([r[1] for r in ok]) * 1000.0 if ok else np.zeros((0, 2))
    absd = np.abs(diffs).ravel()
    # The utterance-initial word start is where the two aligners disagree most (leading
    # breath noise): report the other boundaries on their own as well.
    inner = np.concatenate([np.abs(r[1]).ravel()[1:] for r in ok]) * 1000.0 if ok else absd
    audio_s = sum(r[2] for r in results)
    align_s = sum(r[3] for r in results)

    def ms(value):
        return None if value is None else round(float(value), 2)

    return {
        "data": str(args.data),
        "clips": len(results),
        "aligned": len(ok),
        "failures": failures,
        "boundaries": int(absd.size),
        "median_abs_ms": ms(np.median(absd)) if absd.size else None,
        "p90_abs_ms": ms(np.percentile(absd, 90)) if absd.size else None,
        "median_abs_ms_without_first_start": ms(np.median(inner)) if inner.size else None,
        "p90_abs_ms_without_first_start": ms(np.percentile(inner, 90)) if inner.size else None,
        "first_start_over_100ms": int(sum(abs(r[1][0, 0]) > 0.1 for r in ok)),
        "within_30ms": round(float(np.mean(absd <= 30.0 + 1e-6)), 4) if absd.size else None,
        "mean_signed_start_ms": ms(diffs[:, 0].mean()) if absd.size else None,
        "mean_signed_end_ms": ms(diffs[:, 1].mean()) if absd.size else None,
        "align_s_per_audio_s": round(align_s / audio_s, 4),
        "audio_s": round(audio_s, 2),
        "jobs": args.jobs,
        "wall_s": round(wall, 2),
        "note": "alignment time is per worker process, excluding audio decoding; machine shared "
        "with other jobs",
    }
