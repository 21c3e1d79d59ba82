"""Training front-end throughput on GRID: ``python -m lipsync.bench frontend``.

Runs the whole per-clip front-end of the ``extract_frames`` rule (decode with PyAV,
mediapipe FaceMesh tracking, gap filling, head pose, canonical landmarks, mouth crops)
with a process pool over clips, one BLAS/OpenCV thread per worker, and reports frames
per second of wall time (pool started and warmed first, so interpreter start-up and
the mediapipe import are not counted), the CPU time per frame (all threads of a
worker, which other jobs on a shared machine do not inflate) and the frame rate it
implies on ``--workers`` idle cores, the share of frames with valid / tracked
landmarks, and, if :mod:`lipsync.alignment` is there, forced-alignment seconds per
second of audio (serial, in this process, on the first ``--align-clips`` clips).

Frames per second count the clips that passed; a clip that fails
(``InputError``, e.g. more than ``--max-invalid-share`` invalid frames) is listed
in ``clips_failed``, tracked a second time without the share limit (not timed, no
NPZ written) so that ``valid_share`` / ``tracked_share`` cover every frame of every clip.

Options: ``--clips N`` first N clips (default 20; ``--clips 0`` = all),
``--workers N`` (default 2), ``--out DIR`` also write each clip's frame NPZ to
``DIR/<clip>.npz``, ``--max-invalid-share X`` (default 0.05), ``--data DIR`` GRID folder (default: the shared GRID s1 folder
or ``$LIPSYNC_DATA/grid_s1``), ``--align-clips N`` (default 5, 0 = skip).
The full run of the project: ``python -m lipsync.bench frontend --clips 0 --out results/frames``.
"""

import argparse
import os
import time
from pathlib import Path

import numpy as np

from lipsync.bench import data_dir
from lipsync.workers import WorkerPool

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def _init_worker():
    import cv2

    cv2.setNumThreads(1)
    import mediapipe.python.solutions.face_mesh  # noqa: F401  (import once, not per clip)

    import lipsync.tracking  # noqa: F401


def _warm(_):
    return os.getpid()


def _clip(args):
    """Track one clip; (clip, frames, valid, tracked, seconds, error or None, cpu seconds)."""
    from lipsync.errors import InputError
    from lipsync.tracking import save_frames, track_video

    video, out, max_invalid_share = args
    clip = Path(video).stem
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        data = track_video(video, max_invalid_share=max_invalid_share)
    except InputError as exc:
        elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
        try:  # count its frames anyway, for the valid/tracked shares (no NPZ: the rule would fail)
            data = track_video(video, max_invalid_share=1.0)
        except InputError:
            return clip, 0, 0, 0, elapsed, str(exc), cpu
        return clip, len(data["time"]), int(data["valid"].sum()), int(data["tracked"].sum()), elapsed, str(exc), cpu
    if out is not None:
        save_frames(Path(out) / f"{clip}.npz", data)
    T = len(data["time"])
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    return clip, T, int(data["valid"].sum()), int(data["tracked"].sum()), elapsed, None, cpu


def _alignment_speed(clips, data_dir):
    try:
        from lipsync.alignment import align_transcript, grid_transcript
        from lipsync.audio import load_audio
    except ImportError as exc:
        return {"alignment_note": f"lipsync.alignment not available ({exc}); alignment speed omitted"}
    audio_s = align_s = 0.0
    for clip in clips:
        audio = load_audio(data_dir / "video" / f"{clip}.mpg")
        transcript = grid_transcript(data_dir / "align" / f"{clip}.align")
        t0 = time.perf_counter()
        align_transcript(audio, transcript, source=clip)
        align_s += time.perf_counter() - t0
        audio_s += len(audio) / 16000
    return {
        "alignment_clips": len(clips),
        "alignment_audio_s": audio_s,
        "alignment_s_per_audio_s": align_s / audio_s,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m lipsync.bench frontend")
    parser.add_argument("--clips", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--data", type=Path, default=data_dir("grid_s1"))
    parser.add_argument("--align-clips", type=int, default=5)
    parser.add_argument("--max-invalid-share", type=float, default=0.05)
    args = parser.parse_args(argv)

    videos = sorted((args.data / "video").glob("*.mpg"))
    if args.clips:
        videos = videos[: args.clips]
    if not videos:
        raise SystemExit(f"no .mpg clips under {args.data / 'video'}")
    for var in _THREAD_VARS:  # inherited by the workers
        os.environ[var] = "1"

    # a worker that raises or dies stops the benchmark with its message (lipsync.workers)
    with WorkerPool(args.workers, initializer=_init_worker) as pool:
        t0 = time.perf_counter()
        pool.map(_warm, [(k,) for k in range(args.workers)])
        startup = time.perf_counter() - t0
        t0 = time.perf_counter()
        rows = pool.map(_clip, [((str(v), args.out, args.max_invalid_share),) for v in videos],
                        describe=lambda i: f"tracking {videos[i]}")
        wall = time.perf_counter() - t0

    ok = [r for r in rows if not r[5]]
    failed = {r[0]: r[5] for r in rows if r[5]}
    frames = sum(r[1] for r in ok)
    all_frames = sum(r[1] for r in rows)
    per_clip = np.array([r[4] for r in ok])
    result = {
        "clips": len(videos),
        "workers": args.workers,
        "frames": frames,
        "wall_s": wall,
        "frames_per_s": frames / wall,
        "pool_startup_s": startup,
        "clip_s_median": float(np.median(per_clip)) if len(ok) else None,
        "frames_per_s_per_worker": frames / per_clip.sum() if len(ok) else None,
        # CPU time (all threads of a worker) is what the load of other jobs does not change
        "cpu_ms_per_frame": 1e3 * sum(r[6] for r in ok) / max(frames, 1),
        "frames_per_s_if_cores_idle": args.workers * frames / max(sum(r[6] for r in ok), 1e-9),
        "frames_all_clips": all_frames,
        "valid_share": sum(r[2] for r in rows) / all_frames,
        "tracked_share": sum(r[3] for r in rows) / all_frames,
        "valid_share_written_clips": sum(r[2] for r in ok) / max(frames, 1),
        "clips_failed": failed,
        "load_average_1min": os.getloadavg()[0],
        "note": "measured on a 2-core machine shared with other jobs (see load_average_1min)",
    }
    if args.out is not None:
        result["frames_dir"] = str(args.out)
    if args.align_clips:
        result.update(_alignment_speed([v.stem for v in videos[: args.align_clips]], args.data))
    return result
