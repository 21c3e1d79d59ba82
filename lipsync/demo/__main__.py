"""``python -m lipsync.demo OUT_DIR``: write the demo corpus (see :mod:`lipsync.demo.corpus`)."""

import argparse
import os
import sys
import time

from lipsync.errors import InputError


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m lipsync.demo", description=__doc__)
    parser.add_argument("out_dir", help="output folder (absent, empty, or an earlier demo corpus)")
    parser.add_argument("--sentences", type=int, default=None, help="use only the first N training sentences")
    parser.add_argument("--fps", type=int, default=25)
    parser.add_argument("--size", type=int, default=360, help="frame side in pixels")
    parser.add_argument("--head-motion", type=float, default=1.0, help="head-motion scale (0: still)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), help="worker processes")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)

    start = time.perf_counter()

    def progress(cid, n_frames):
        if not args.quiet:
            print(f"{cid}: {n_frames} frames ({time.perf_counter() - start:.1f} s)", file=sys.stderr)

    from lipsync.demo.corpus import generate_corpus

    try:
        result = generate_corpus(
            args.out_dir,
            n_sentences=args.sentences,
            fps=args.fps,
            size=args.size,
            head_motion=args.head_motion,
            seed=args.seed,
            jobs=args.jobs,
            progress=progress,
        )
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(
        f"wrote {len(result['clips'])} clips, {result['n_frames']} frames ({result['duration_s']:.1f} s of video) "
        f"to {result['out_dir']} in {time.perf_counter() - start:.1f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
