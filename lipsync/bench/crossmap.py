"""Benchmark cross-mapping on the real workload: ``python -m lipsync.bench crossmap [options]``.

``python -m lipsync.bench crossmap [--results DIR] [--character NAME] [--clips N] [--threads N]
[--tol T] [--regularisation S] [--tight-frames N] [--seed-settings] [--quality S ...] [--every N]``

Reads a finished workflow run in ``DIR`` (default ``results``; for GRID s1 the run of
``examples/grid_s1.yaml``, see the README): the NNLS weights of its training clips
(``weights/*.tsv``, real tracked clips) and the character's sculpts
(``characters/<character>/sculpts.npz``, default ``ict_facekit``: the sculpts the workflow
drafted). ``--clips N`` takes N clips evenly spread over the sorted clip ids (0: all).
Cross-maps them as the workflow's crossmap rule does (:func:`lipsync.crossmap.crossmap_clips`,
all frames in one solve, the library's default ``tol`` and ``regularisation`` unless given, two
threads) and records frames/s, CPU ms a frame, Gauss-Newton iterations, the change from the
NNLS weights, the CPU steal share and the load average.

Distance to a tight solve: on ``--tight-frames`` frames (contiguous runs from a few clips) the
same energy is solved on the reference path (every frame on its own from its NNLS weights, a
fresh Schur complement each iteration, ``tol=1e-9``); the fast weights' meshes (the constrained
Poisson solve at those weights) are compared with the tight solution's meshes (cm on the ICT
head) and weights. ``--seed-settings`` also runs the previous workflow settings on the same
clips back to back (clip by clip, ``tol=1e-6``, no ridge) for comparison. Writes
``results/bench/crossmap.json`` (through ``python -m lipsync.bench``). ``--quality S ...``
cross-maps the clips at each ridge strength and scores the held-out quality of the mouth models
trained on them (:func:`quality_by_strength`): how the default strength is chosen. Without the inputs it
stops and says which files are missing and how to make them.
"""

import argparse
import os
import time
from pathlib import Path

import numpy as np

TIGHT = dict(sequence=False, secant=False, refresh=1, tol=1e-9, max_iter=200)


def missing_inputs(results, character):
    """What of a finished run the benchmark reads is missing in ``results`` (list of str)."""
    results = Path(results)
    sculpts = results / "characters" / character / "sculpts.npz"
    return ([str(sculpts)] if not sculpts.is_file() else []) + \
        ([str(results / "weights" / "*.tsv")] if not any((results / "weights").glob("*.tsv")) else [])


def inputs(results, character):
    """The weights TSVs (sorted) and the sculpts NPZ of a finished run; SystemExit if missing."""
    missing = missing_inputs(results, character)
    results = Path(results)
    sculpts = results / "characters" / character / "sculpts.npz"
    weights = sorted((results / "weights").glob("*.tsv"))
    if missing:
        raise SystemExit(
            f"crossmap benchmark: missing {', '.join(missing)}; it reads a finished workflow run: make one "
            "with `snakemake --configfile examples/grid_s1.yaml` (README, worked example; the GRID run "
            f"with the ICT head), or point --results at one")
    return weights, sculpts


def pick(items, n):
    """``n`` items evenly spread over ``items`` (all if ``n`` is 0 or at least their number)."""
    if n <= 0 or n >= len(items):
        return list(items)
    return [items[i] for i in np.linspace(0, len(items) - 1, n).round().astype(int)]


def _timed(fn):
    from lipsync.bench.meshik import machine_jiffies

    t, c, j = time.perf_counter(), time.process_time(), machine_jiffies()
    out = fn()
    wall, cpu, j2 = time.perf_counter() - t, time.process_time() - c, machine_jiffies()
    steal = (j2[0] - j[0]) / max(j2[1] - j[1], 1) if j and j2 else None
    return out, {"wall_s": wall, "cpu_s": cpu, "cpu_stolen_share": steal}


def _rates(results, timing):
    valid = np.concatenate([r["valid"] for r in results])
    its = np.concatenate([r["iterations"] for r in results])[valid]
    change = np.concatenate([r["nnls_change"] for r in results])[valid]
    n = int(valid.sum())
    return {"frames": n, "fps": n / timing["wall_s"], "cpu_ms_per_frame": 1e3 * timing["cpu_s"] / n, **timing,
            "iterations": {"median": float(np.median(its)), "mean": float(its.mean()),
                           "p95": float(np.percentile(its, 95)), "max": int(its.max())},
            "nnls_change": {"median": float(np.median(change)), "p95": float(np.percentile(change, 95))}}


def tight_distance(ik, sculpts, clip_weights, fast, n_frames, regularisation, threads):
    """Weights and meshes of the fast results against a tight solve of the same energy.

    The frames: contiguous runs of up to 12 valid frames from clips spread over the set.
    Returns the largest and median per-frame mesh distance (mesh units) and weight change.
    """
    from lipsync.crossmap import nnls_prior
    from lipsync.sculpts import control_targets

    controls, neutral = sculpts["controls"], int(sculpts["neutral_index"])
    rows_nnls, rows_fast = [], []
    for c in pick(range(len(clip_weights)), max(1, -(-n_frames // 12))):
        ok = np.nonzero(fast[c]["valid"])[0][:12]
        rows_nnls.append(clip_weights[c][ok])
        rows_fast.append(fast[c]["weights"][ok])
    W = np.concatenate(rows_nnls)[:n_frames]
    Wf = np.concatenate(rows_fast)[:n_frames]
    targets = control_targets(W, sculpts["sculpts"], controls, neutral)
    kw = dict(prior=nnls_prior(W, neutral), strength=regularisation, threads=threads)
    (tight, timing) = _timed(lambda: ik.solve(controls, targets, w0=W, **TIGHT, **kw))
    # the fast weights' meshes: the constrained Poisson solve at those weights (no step taken)
    at_fast = ik.solve(controls, targets, w0=Wf, max_iter=0, sequence=False, **kw)
    mesh = np.linalg.norm(at_fast.points - tight.points, axis=2).max(axis=1)
    dw = np.abs(Wf - tight.weights).max(axis=1)
    return {"frames": len(W), "settings": "reference path (sequence=False, secant=False, refresh=1), tol=1e-9",
            "tight_converged": int(tight.converged.sum()),
            "tight_iterations_median": float(np.median(tight.iterations)),
            "tight_cpu_ms_per_frame": 1e3 * timing["cpu_s"] / len(W),
            "mesh_distance_max": float(mesh.max()), "mesh_distance_median": float(np.median(mesh)),
            "weights_distance_max": float(dw.max()), "weights_distance_median": float(np.median(dw)),
            "energy_excess_max_relative_to_median": float(np.max(at_fast.energy - tight.energy)
                                                          / np.median(tight.energy))}


QUALITY_METRICS = ("lve_mm2", "opening_corr", "landmark_error", "bilabial_closure", "character_lve_mm2",
                   "weight_rmse")
LINKED = ("alignment", "frames", "keyshapes", "characters")


def quality_by_strength(results, character, paths, times, clip_weights, strengths, every, threads, tol):
    """Held-out animation quality of the models trained on cross-mapped weights, per strength.

    For each ridge strength the clips are cross-mapped (as the workflow does) and
    :func:`lipsync.bench.quality` scores the models fitted on them: every ``every``-th clip
    held out, the rest trained on (the project's config's model settings). The run's other
    inputs (alignment, frames, key-shapes, sculpts) are linked into a scratch folder beside the
    new cross-mapping. ``lve_mm2``, ``opening_corr``, ``landmark_error`` and
    ``bilabial_closure`` compare with the actor's tracked landmarks, the same for every
    strength; ``character_lve_mm2`` and ``weight_rmse`` with each strength's own cross-mapped
    weights of the held-out clips.
    """
    import tempfile

    from lipsync import crossmap as cm
    from lipsync.bench.quality import _character, _config_models

    settings, _ = _config_models(Path(__file__).resolve().parents[2] / "config.yaml")
    settings = {k: v for k, v in settings.items() if isinstance(v, dict)}
    sculpts_path = Path(results) / "characters" / character / "sculpts.npz"
    out = {"every": every, "clips": len(paths), "metrics_of": ["context", "ezzat", "measured"], "by_strength": {}}
    for strength in strengths:
        mapped, timing = _timed(lambda: cm.crossmap_clips(sculpts_path, clip_weights, threads=threads, tol=tol,
                                                          regularisation=strength))
        with tempfile.TemporaryDirectory() as scratch:
            scratch = Path(scratch)
            for name in LINKED:
                (scratch / name).symlink_to(Path(results).resolve() / name)
            (scratch / "crossmap" / character).mkdir(parents=True)
            cm.save_crossmap(scratch / "crossmap" / character / "crossmap.npz", [p.stem for p in paths], times, mapped)
            doc = _character(scratch, character, every, settings)
        row = {"crossmap": _rates(mapped, timing), "n_train": doc["n_train"], "n_held_out": doc["n_held_out"]}
        for method in out["metrics_of"]:
            values = doc["methods"].get(method, {})
            row[method] = {k: values.get(k) for k in QUALITY_METRICS}
        out["by_strength"][str(strength)] = row
        print(f"[quality strength={strength}] {row}", flush=True)
    return out


def main(argv=None):
    from lipsync import crossmap as cm
    from lipsync.blendfit import load_weights
    from lipsync.sculpts import load_sculpts

    ap = argparse.ArgumentParser(prog="python -m lipsync.bench crossmap", description=__doc__)
    ap.add_argument("--results", default="results")
    ap.add_argument("--character", default="ict_facekit")
    ap.add_argument("--clips", type=int, default=40, help="clips evenly spread over the run's (0: all)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--tol", type=float, default=cm.TOL)
    ap.add_argument("--regularisation", type=float, default=cm.REGULARISATION)
    ap.add_argument("--tight-frames", type=int, default=48)
    ap.add_argument("--seed-settings", action="store_true",
                    help="also run the previous settings (clip by clip, tol 1e-6, no ridge)")
    ap.add_argument("--quality", type=float, nargs="*", default=None, metavar="STRENGTH",
                    help="also score the held-out quality of models trained on the clips cross-mapped at "
                         "each of these ridge strengths")
    ap.add_argument("--every", type=int, default=5, help="with --quality: hold out every N-th clip")
    args = ap.parse_args(argv)
    paths, sculpts_path = inputs(args.results, args.character)
    paths = pick(paths, args.clips)
    tables = [load_weights(p) for p in paths]
    times = [table["time"].to_numpy(float) for table, _ in tables]
    clip_weights = [W for _, W in tables]
    sculpts = load_sculpts(sculpts_path)
    out = {"results": str(Path(args.results).resolve()), "character": args.character,
           "clips": [p.stem for p in paths], "key_shapes": int(len(sculpts["sculpts"])),
           "vertices": int(len(sculpts["rest"])), "control_vertices": int(len(sculpts["controls"])),
           "settings": {"tol": args.tol, "regularisation": args.regularisation, "threads": args.threads,
                        "max_iter": 30, "layout": "all frames in one solve (lipsync.crossmap.crossmap_clips)"},
           "note": "2-core machine shared with other jobs: CPU times and the steal share say how loaded",
           "load_average_start": list(os.getloadavg())}
    # warm-up: numba kernels and the factorisation of the control set, outside the timings
    ik = cm.build_meshik(sculpts)
    cm.crossmap_weights(ik, sculpts, clip_weights[0][:4], tol=args.tol, regularisation=args.regularisation,
                        threads=args.threads)
    fast, timing = _timed(lambda: cm.crossmap_clips(sculpts_path, clip_weights, threads=args.threads, tol=args.tol,
                                                    regularisation=args.regularisation))
    out["workflow"] = _rates(fast, timing)
    print(f"[crossmap] {out['workflow']}", flush=True)
    if args.seed_settings:
        seed, timing = _timed(lambda: [cm.crossmap_weights(ik, sculpts, W, tol=1e-6, regularisation=0.0,
                                                           threads=args.threads) for W in clip_weights])
        out["seed_settings"] = {"settings": "clip by clip, tol=1e-6, regularisation=0", **_rates(seed, timing)}
        out["speedup_fps"] = out["workflow"]["fps"] / out["seed_settings"]["fps"]
        out["speedup_cpu"] = out["seed_settings"]["cpu_ms_per_frame"] / out["workflow"]["cpu_ms_per_frame"]
        print(f"[seed settings] {out['seed_settings']}", flush=True)
    if args.tight_frames > 0:
        out["vs_tight"] = tight_distance(ik, sculpts, clip_weights, fast, args.tight_frames, args.regularisation,
                                         args.threads)
        print(f"[tight] {out['vs_tight']}", flush=True)
    if args.quality:
        out["quality"] = quality_by_strength(args.results, args.character, paths, times, clip_weights, args.quality,
                                             args.every, args.threads, args.tol)
    out["load_average_end"] = list(os.getloadavg())
    return out
