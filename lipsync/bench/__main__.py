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
        names = [n for n in BENCHMARKS if importlib.util.find_spec(f"lipsync.bench.{n}")]
    elif importlib.util.find_spec(f"lipsync.bench.{name}") is None:
        print(f"unknown benchmark {name!r}; known: {', '.join(BENCHMARKS)}", file=sys.stderr)
        return 2
    else:
        names = [name]
    for n in names:
        run(n, rest)
    return 0


if __name__ == "__main__":
    sys.exit(main())
