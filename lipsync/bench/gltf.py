"""Benchmark of the glTF output and the report's 3D player, on a finished run.

``python -m lipsync.bench gltf [--results results] [--repeats 3] [--frames 300] [--data DIR]``

Per character of the run (medians over its lines):

- ``.glb`` size, duration and MB per second of animation, beside the USD file's (point cache +
  blendshape variant) of the same lines; the ARKit ``.glb`` where there is one;
- the time :func:`lipsync.gltf_export.write_sculpts_glb` takes for one line (rewritten into a
  scratch folder from the run's trajectory and sculpts) and its script twin;

the ICT head animated as in the ``usd`` benchmark (all its blendshapes under the same smooth
random weights, ``--frames`` at 25 fps): ``.glb`` size and MB per second, quantised and float32,
against the ``.usdc`` point cache of the same animation (``--data``, the shared data folder);

and the report page: Chromium (headless) loads ``report.html`` from disk ``repeats`` times;
``load_ms`` is the page's own navigation timing (``loadEventEnd``), with the number of lines
and of 3D players on the page. Nothing of three.js loads until a player is clicked.
"""

import argparse
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

_PROBE = (
    "<script>window.addEventListener('load', function () { setTimeout(function () {"
    " var n = performance.getEntriesByType('navigation')[0];"
    " var m = document.createElement('pre'); m.id = 'loadtime';"
    " m.textContent = 'LOADTIME ' + n.domContentLoadedEventEnd + ' ' + n.loadEventEnd;"
    " document.body.appendChild(m); }, 0); });</script>"
)


def _sizes(results, character):
    from lipsync.gltf_export import read_glb

    rows = []
    for glb in sorted((results / "gltf" / character).glob("*.glb")):
        if glb.name.endswith(".arkit.glb"):
            continue
        extras = read_glb(glb)["extras"]
        seconds = extras["frames"] / extras["fps"]
        usd = next(iter(sorted((results / "usd" / character).glob(f"{glb.stem}.usd[acz]"))), None)
        arkit = glb.with_name(f"{glb.stem}.arkit.glb")
        rows.append({"seconds": seconds, "glb_mb": glb.stat().st_size / 1e6,
                     "usd_mb": usd.stat().st_size / 1e6 if usd else float("nan"),
                     "arkit_mb": arkit.stat().st_size / 1e6 if arkit.is_file() else float("nan")})
    if not rows:
        return None
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
    per_s = lambda key: statistics.median(r[key] / r["seconds"] for r in rows)  # noqa: E731
    return {"lines": len(rows), "seconds_median": med["seconds"], "glb_mb_median": med["glb_mb"],
            "glb_mb_per_s": per_s("glb_mb"), "usd_mb_per_s": per_s("usd_mb"),
            "glb_share_of_usd": per_s("glb_mb") / per_s("usd_mb"),
            "arkit_glb_mb_per_s": None if np.isnan(med["arkit_mb"]) else per_s("arkit_mb")}


def _write_time(results, character, repeats):
    from lipsync.gltf_export import write_sculpts_glb
    from lipsync.player import write_glb_script
    from lipsync.sculpts import load_sculpts, sculpts_path

    trajectories = sorted((results / "trajectories" / character).glob("*.npz"))
    if not trajectories:
        return {}
    sculpts = load_sculpts(sculpts_path(results / "manifests" / "sculpts" / f"{character}.tsv"))
    with np.load(trajectories[0]) as npz:
        weights, fps = npz["weights"], float(npz["fps"])
    glb_s, twin_s = [], []
    with tempfile.TemporaryDirectory() as scratch:
        for _ in range(repeats):
            t0 = time.perf_counter()
            path = write_sculpts_glb(Path(scratch) / "line.glb", sculpts, weights, fps)
            t1 = time.perf_counter()
            write_glb_script(path)
            glb_s.append(t1 - t0)
            twin_s.append(time.perf_counter() - t1)
    return {"write_glb_ms": 1e3 * statistics.median(glb_s), "write_twin_ms": 1e3 * statistics.median(twin_s),
            "frames": int(len(weights)), "vertices": int(len(sculpts["rest"])),
            "morph_targets": int(len(sculpts["sculpts"]))}


def _ict_rig(data, frames, repeats):
    from lipsync.bench.usd import FPS, _animation
    from lipsync.gltf_export import write_glb
    from lipsync.render import triangulate
    from lipsync.usd_export import write_animated_mesh

    folder = data / "ict_facekit" / "FaceXModel"
    if not folder.is_dir():
        return {}
    rest, counts, indices, sculpts, weights, points = _animation(folder, frames)
    seconds = frames / FPS
    out = {"frames": frames, "fps": FPS, "vertices": len(rest), "morph_targets": len(sculpts)}
    with tempfile.TemporaryDirectory() as scratch:
        usd = write_animated_mesh(Path(scratch) / "a.usdc", points, counts, indices, FPS)
        out["usdc_point_cache_MB_per_s"] = usd.stat().st_size / 1e6 / seconds
        for name, quantize in (("quantized", True), ("float32", False)):
            path = Path(scratch) / f"{name}.glb"
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                write_glb(path, rest, triangulate(counts, indices), sculpts, weights, FPS, quantize=quantize)
                times.append(time.perf_counter() - t0)
            mb = path.stat().st_size / 1e6
            out[name] = {"file_MB": mb, "MB_per_second_of_animation": mb / seconds,
                         "share_of_point_cache": mb / seconds / out["usdc_point_cache_MB_per_s"],
                         "write_s": statistics.median(times)}
    return out


def _page_load(results, repeats):
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    report = results / "report.html"
    if exe is None or not report.is_file():
        return {}
    page = report.read_text(encoding="utf-8")
    probe = results / ".bench_probe.html"
    probe.write_text(page.replace("</body>", _PROBE + "</body>"), encoding="utf-8")
    loads, ready, walls = [], [], []
    try:
        with tempfile.TemporaryDirectory() as profile:
            for _ in range(repeats):
                t0 = time.perf_counter()
                out = subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                                      "--disable-background-networking", "--disable-component-update",
                                      "--disable-sync", "--disable-dev-shm-usage", f"--user-data-dir={profile}",
                                      "--dump-dom", probe.as_uri()], capture_output=True, text=True, timeout=120)
                walls.append(time.perf_counter() - t0)
                line = [s for s in out.stdout.splitlines() if "LOADTIME " in s][-1]
                dom, load = line.split("LOADTIME ", 1)[1].split("<")[0].split()
                ready.append(float(dom))
                loads.append(float(load))
    finally:
        probe.unlink(missing_ok=True)
    table = page.split('<section id="utterances">', 1)[-1].split("</section>", 1)[0]
    return {"lines": table.count("<tr>") - 1, "players": page.count('class="player"'),
            "page_kb": len(page.encode()) / 1e3, "dom_content_loaded_ms": statistics.median(ready),
            "load_ms": statistics.median(loads), "chromium_wall_s": statistics.median(walls)}


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m lipsync.bench gltf")
    parser.add_argument("--results", default="results")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--data", type=Path, default=None)
    args = parser.parse_args(argv)
    results = Path(args.results).resolve()
    out = {"results": str(results.resolve()), "characters": {}}
    for folder in sorted((results / "gltf").glob("*")):
        sizes = _sizes(results, folder.name)
        if sizes:
            out["characters"][folder.name] = {**sizes, **_write_time(results, folder.name, args.repeats)}
    out["report"] = _page_load(results, args.repeats)
    from lipsync.bench import data_dir

    out["ict_rig"] = _ict_rig(args.data or data_dir(), args.frames, args.repeats)
    out["note"] = "measured on a shared 2-core machine under load from other jobs"
    return out
