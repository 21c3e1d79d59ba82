"""Benchmarks: ``python -m lipsync.bench NAME [options]`` writes ``results/bench/NAME.json``.

Each benchmark is a module ``lipsync.bench.NAME`` with a ``main(argv)`` function that
returns a JSON-serialisable dict; medians over repeats, measured on this machine.
"""

import json
import os
import platform
import time
from pathlib import Path


def data_dir(name=""):
    """The shared data folder (``$LIPSYNC_DATA``, else ``../shared/data`` beside the
    repository), or its subfolder ``name`` (e.g. ``"grid_s1"``)."""
    env = os.environ.get("LIPSYNC_DATA")
    base = Path(env) if env else Path(__file__).resolve().parents[3] / "shared" / "data"
    return base / name if name else base


def machine_info():
    """Describe the machine a benchmark ran on (cores, Python, date)."""
    return {
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "machine": platform.machine(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def write_result(name, result, out_dir="results/bench"):
    """Write ``result`` (a dict) as ``out_dir/name.json`` and return the path."""
    from lipsync.atomic import write_text

    path = Path(out_dir) / f"{name}.json"
    payload = {"benchmark": name, "machine": machine_info(), **result}
    write_text(path, json.dumps(payload, indent=2, default=float) + "\n")
    return path
