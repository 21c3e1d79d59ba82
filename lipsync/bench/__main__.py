"""``python -m lipsync.bench NAME [args]``: run one benchmark, or ``all``."""

import importlib
import importlib.util
import json
import sys

from lipsync.bench import write_result

BENCHMARKS = ("frontend", "alignment", "keyshapes", "meshik", "crossmap", "synthesis", "usd", "gltf", "quality", "batch")


def run(name, argv):
    module = importlib.import_module(f"lipsync.bench.{name}")
    result = module.main(argv)
    path = write_result(name, result)
    print(json.dumps(result, indent=2, default=float))
    print(f"wrote {path}", file=sys.stderr)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__ + "\nbenchmarks: " + ", ".join(BENCHMARKS))
        return 0
    name, rest = argv[0], argv[1:]
    if name == "all":
        plan = [(n, rest) for n in BENCHMARKS if importlib.util.find_spec(f"lipsync.bench.{n}")]
        plan = _with_inputs(plan)
    elif importlib.util.find_spec(f"lipsync.bench.{name}") is None:
        print(f"unknown benchmark {name!r}; known: {', '.join(BENCHMARKS)}", file=sys.stderr)
        return 2
    else:
        plan = [(name, rest)]
    for n, args in plan:
        run(n, args)
    return 0


def _with_inputs(plan):
    """The plan of ``all``, made runnable on a fresh clone: stop at once if the shared data
    is missing; if the frame files the keyshapes benchmark reads are missing, the frontend
    benchmark (which tracks clips anyway) runs on every GRID clip and writes them first; without
    a finished run with the ICT head in ``results`` the crossmap benchmark is left out."""
    from pathlib import Path

    from lipsync.bench import data_dir
    from lipsync.bench.keyshapes import FRONTEND_FRAMES_ARGS, MAKE_FRAMES

    missing = [str(d) for d in (data_dir("grid_s1") / "video", data_dir("ict_facekit")) if not d.is_dir()]
    if missing:
        raise SystemExit(f"the benchmarks read the shared data, not found: {', '.join(missing)} "
                         "(set LIPSYNC_DATA to the folder holding grid_s1 and ict_facekit)")
    from lipsync.bench.crossmap import missing_inputs

    missing = missing_inputs("results", "ict_facekit")
    if missing and any(n == "crossmap" for n, _ in plan):
        print(f"skipping the crossmap benchmark: it reads a finished workflow run, missing {', '.join(missing)}",
              file=sys.stderr)
        plan = [(n, args) for n, args in plan if n != "crossmap"]
    frames = Path("results/frames")
    if not any(frames.glob("*.npz")):
        print(f"{frames} holds no frame files: running `{MAKE_FRAMES}` first (the keyshapes and quality "
              "benchmarks read them)", file=sys.stderr)
        plan = [("frontend", list(FRONTEND_FRAMES_ARGS))] + [(n, args) for n, args in plan if n != "frontend"]
    return plan


if __name__ == "__main__":
    sys.exit(main())
