"""Benchmark of key-shape identification at scale: ``python -m lipsync.bench keyshapes``.

Sections (each in the JSON under ``results/bench/keyshapes.json``):

``scale``
    :func:`lipsync.affinity.select_exemplars` with the default settings on N = 15,000 and
    36,000 frames: the real GRID landmark features, repeated with small Gaussian noise
    (1 % of the feature spread) up to N. Each size runs in a fresh process: wall time, CPU
    time, peak RSS (``ru_maxrss``), K, and the NNLS time per frame.
``quality``
    Exact dense AP against the staged path on a subset where exact AP fits (default 4,000
    frames of whole clips), at two preferences and two chunk sizes, with and without merged
    near-duplicates: K, exemplars shared (identical frames, and frames within 10 % of the
    spread of an exact exemplar), and the NNLS relative reconstruction error of each.
``grid``
    Whole-set identification on all frame files (K, time, peak RSS, metrics table: AP vs
    k-means vs PCA with the same K).
``features``
    Held-out comparison of the feature kinds: key-shapes from 80 % of the clips, NNLS fit of
    the other 20 %, error in the kind's own feature space and in the landmark space (mouth
    and jaw landmarks rebuilt as the same blend of the key-shapes' landmarks).

Options: ``--frames DIR`` (default ``results/frames``), ``--sizes 15000 36000``,
``--subset 4000``, ``--sections scale quality grid features``.
"""

import argparse
import json
import resource
import time
from pathlib import Path

import numpy as np


#: The frontend benchmark's arguments that make it write the frame files this benchmark
#: reads (all GRID s1 clips), and the whole command.
FRONTEND_FRAMES_ARGS = ("--clips", "0", "--out", "results/frames")
MAKE_FRAMES = "python -m lipsync.bench frontend " + " ".join(FRONTEND_FRAMES_ARGS)


def _grid_files(frames_dir):
    files = sorted(Path(frames_dir).glob("*.npz"))
    if not files:
        raise SystemExit(f"no frame NPZ files in {frames_dir}: {MAKE_FRAMES} makes them from the GRID clips")
    return files


def _landmark_features(files):
    """Real landmark features of all valid frames, with clip numbers."""
    from lipsync.features import FrameFeaturizer
    from lipsync.tracking import load_frames

    recs = [load_frames(f, ("valid", "canonical")) for f in files]
    canon = np.concatenate([r["canonical"][r["valid"]] for r in recs]).astype(float)
    groups = np.concatenate([np.full(int(r["valid"].sum()), c) for c, r in enumerate(recs)])
    fz = FrameFeaturizer("landmarks").fit(canon)
    return fz.transform_valid(canon), groups


def _scaled(X, groups, n, rng):
    spread = np.sqrt(((X - X.mean(0)) ** 2).sum(1).mean())
    reps = -(-n // len(X))
    Xn = np.concatenate([X] * reps)[:n]
    Xn = Xn + rng.normal(scale=0.01 * spread / np.sqrt(X.shape[1]), size=Xn.shape)
    Xn[: len(X)] = X[:n]
    g = np.concatenate([groups + r * (groups.max() + 1) for r in range(reps)])[:n]
    return Xn, g


def _run_scale(frames_dir, n, config):
    from lipsync.affinity import median_similarity, select_exemplars
    from lipsync.nnls import nnls_weights

    X, groups = _landmark_features(_grid_files(frames_dir))
    X, groups = _scaled(X, groups, n, np.random.default_rng(0))
    pref = median_similarity(X) * config.pop("preference_factor")
    # compile the AP kernel outside the timed region (it is cached on disk after the first run)
    select_exemplars(X[:50], preference=pref)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0, c0 = time.perf_counter(), time.process_time()
    ex, labels, stats = select_exemplars(X, groups, pref, **config)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t1, c1 = time.perf_counter(), time.process_time()
    W, res = nnls_weights(X, X[ex])
    nnls_s, nnls_cpu = time.perf_counter() - t1, time.process_time() - c1
    return {"n_frames": n, "K": len(ex), "wall_s": wall, "cpu_s": cpu,
            "peak_rss_gib": rss / 2**20, "rss_before_ap_gib": rss0 / 2**20,
            "nnls_us_per_frame": 1e6 * nnls_s / n, "nnls_cpu_us_per_frame": 1e6 * nnls_cpu / n,
            "stats": stats}


def scale_section(frames_dir, sizes, config):
    from lipsync.workers import run_in_process

    out = []
    for n in sizes:
        # a fresh process per size, for its own peak RSS; one that fails or dies fails the benchmark
        out.append(run_in_process(_run_scale, frames_dir, n, dict(config), what=f"AP on {n} frames"))
        print(json.dumps(out[-1], default=float), flush=True)
    return out


def _relerr(X, S, spread):
    from lipsync.nnls import nnls_weights

    W, res = nnls_weights(X, S)
    rel = res / spread
    return W, {"mean": float(rel.mean()), "p95": float(np.percentile(rel, 95))}


def quality_section(frames_dir, subset, config, factors=(30.0, 5.0), chunk_sizes=(1000, 2000)):
    """Exact AP against the staged path (and staged with merged duplicates) on a subset."""
    from lipsync.affinity import median_similarity, select_exemplars

    X, groups = _landmark_features(_grid_files(frames_dir))
    rng = np.random.default_rng(1)
    clips = rng.permutation(groups.max() + 1)
    keep = np.isin(groups, clips[: int(np.ceil(subset / np.bincount(groups).mean()))])
    X, groups = X[keep][:subset], groups[keep][:subset]
    spread = np.sqrt(((X - X.mean(0)) ** 2).sum(1).mean())
    out = {"n_frames": len(X), "runs": []}
    common = dict(damping=config["damping"], max_iter=config["max_iter"],
                  oversegment=config["oversegment"])
    for factor in factors:
        pref = median_similarity(X) * factor
        runs = [("exact", dict(max_exact=len(X) + 1))]
        for c in chunk_sizes:
            runs.append((f"staged_chunk{c}", dict(max_exact=c, chunk_size=c)))
        runs.append((f"staged_chunk{chunk_sizes[0]}_merged0.1",
                     dict(max_exact=chunk_sizes[0], chunk_size=chunk_sizes[0],
                          dedup_threshold=0.1)))
        exact = None
        for name, kw in runs:
            t0, c0 = time.perf_counter(), time.process_time()
            ex, _, stats = select_exemplars(X, groups, pref, **common, **kw)
            row = {"preference_factor": factor, "run": name, "K": len(ex),
                   "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                   "error": _relerr(X, X[ex], spread)[1], "stats": stats}
            if exact is None:
                exact = ex
            else:
                d = np.sqrt(((X[ex][:, None] - X[exact][None]) ** 2).sum(2)).min(1)
                row["shared_exemplars"] = int(len(np.intersect1d(ex, exact)))
                row["within_0.1_spread_of_an_exact_exemplar"] = int((d < 0.1 * spread).sum())
            out["runs"].append(row)
            print(json.dumps(row, default=float), flush=True)
    return out


def grid_section(frames_dir, config):
    from lipsync.keyshapes import identify_keyshapes, keyshape_metrics

    files = _grid_files(frames_dir)
    identify_keyshapes(files[:2], **config)  # kernel compiled and imports done
    t0 = time.perf_counter()
    ks = identify_keyshapes(files, **config)
    wall = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    metrics = keyshape_metrics(ks)
    return {"n_clips": len(files), "n_frames": int(len(ks.train_features_)),
            "K": ks.n_keyshapes_, "wall_s": wall, "peak_rss_gib_process": rss,
            "stats": ks.stats_, "metrics": metrics, "neutral_index": ks.neutral_index_,
            "cluster_sizes": ks.cluster_size_.tolist()}


def features_section(frames_dir, config, kinds=("landmarks", "appearance", "both")):
    from lipsync.keyshapes import KeyShapes, identify_keyshapes
    from lipsync.nnls import nnls_weights
    from lipsync.tracking import load_frames

    files = _grid_files(frames_dir)
    rng = np.random.default_rng(2)
    order = rng.permutation(len(files))
    n_test = max(1, len(files) // 5)
    test = [files[i] for i in sorted(order[:n_test])]
    train = [files[i] for i in sorted(order[n_test:])]
    recs = [load_frames(f, KeyShapes.FRAME_FIELDS) for f in test]
    out = {"n_train_clips": len(train), "n_test_clips": len(test)}
    for kind in kinds:
        t0 = time.perf_counter()
        ks = identify_keyshapes(train, **dict(config, features=kind))
        F = np.concatenate([ks.transform(r)[0] for r in recs])
        canon = np.concatenate([r["canonical"] for r in recs]).astype(float)
        ok = np.isfinite(F).all(1)
        F, canon = F[ok], canon[ok]
        W, res = nnls_weights(F, ks.keyshapes_)
        idx = ks.featurizer_.landmark_indices_
        L = canon[:, idx].reshape(len(canon), -1) / ks.featurizer_.scale_
        LS = ks.canonical_[:, idx].reshape(ks.n_keyshapes_, -1) / ks.featurizer_.scale_
        lspread = np.sqrt(((L - L.mean(0)) ** 2).sum(1).mean())
        lres = np.linalg.norm(L - W @ LS, axis=1) / lspread
        rel = res / ks.feature_spread_
        out[kind] = {"K": ks.n_keyshapes_, "seconds": time.perf_counter() - t0,
                     "feature_error": {"mean": float(rel.mean()),
                                       "p95": float(np.percentile(rel, 95))},
                     "landmark_error": {"mean": float(lres.mean()),
                                        "p95": float(np.percentile(lres, 95))}}
        print(kind, json.dumps(out[kind]), flush=True)
    return out


def main(argv):
    from lipsync.keyshapes import KeyShapes

    ap = argparse.ArgumentParser(prog="python -m lipsync.bench keyshapes")
    ap.add_argument("--frames", default="results/frames")
    ap.add_argument("--sizes", type=int, nargs="+", default=[15000, 36000])
    ap.add_argument("--subset", type=int, default=4000)
    ap.add_argument("--sections", nargs="+", default=["scale", "quality", "grid", "features"])
    args = ap.parse_args(argv)
    defaults = KeyShapes().get_params()
    ap_config = {k: defaults[k] for k in ("preference_factor", "damping", "max_iter",
                                          "max_exact", "chunk_size", "dedup_threshold",
                                          "oversegment")}
    _grid_files(args.frames)  # before any work: a clear message if they are missing
    result = {"defaults": defaults, "load_note": "2 shared cores, measured under load from "
              "other jobs: wall times are upper bounds, CPU times are closer to idle cost"}
    if "scale" in args.sections:
        result["scale"] = scale_section(args.frames, args.sizes, ap_config)
    if "quality" in args.sections:
        result["quality"] = quality_section(args.frames, args.subset, ap_config)
    if "grid" in args.sections:
        result["grid"] = grid_section(args.frames, defaults)
    if "features" in args.sections:
        result["features"] = features_section(args.frames, defaults)
    return result
