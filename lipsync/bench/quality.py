"""Benchmark: held-out animation quality on GRID s1, synthesis (Eq. 2) against baselines.

``python -m lipsync.bench quality [--data DIR] [--results DIR] [--crossmap-dir DIR]
[--keyshapes NPZ | --save-keyshapes NPZ] [--preference-factor F] [--variance-floor V]
[--lam L] [--duration-weight A] [--sweep]``

Identifying key-shapes on ~13k training frames takes minutes; ``--save-keyshapes`` keeps
them so later runs (``--keyshapes``) only fit weights, the model and evaluate (~1.5 min).

Split (fixed): the clip ids of ``DATA/video/*.mpg`` sorted; clip i (0-based) is held out
when ``i % 10 == 0`` (GRID s1: 20 held-out, 180 training clips). Clips without a frame
NPZ are left out of both sides and listed.

Inputs, per clip (``RESULTS`` defaults to ``results``):

- frames: ``RESULTS/frames/<clip>.npz`` (:mod:`lipsync.tracking`): frame times, fps,
  validity, head-pose-free landmarks, inter-ocular distance;
- phones: ``RESULTS/alignment/<clip>.TextGrid`` where present (the align_phonemes rule),
  else the runs of ``RESULTS/alignment/<clip>.labels.tsv`` (``frame``, ``time``, ``phone``),
  else computed here with :func:`lipsync.alignment.align_grid` from the corpus ``.align``
  word times and the clip's audio;
- "real" weights: with ``--crossmap-dir``, ``DIR/<clip>.tsv`` (``frame``, ``time``,
  ``w_0`` ..; the MeshIK cross-mapped weights of one character); without it, the
  performer's weights: NNLS key-shape weights (:func:`lipsync.blendfit.fit_clip`) of the
  key-shapes in ``--keyshapes``, or of key-shapes identified here on the training clips
  (landmark features, AP defaults of :class:`lipsync.keyshapes.KeyShapes`).

The phoneme model is fitted on the training clips' weights and frame labels; λ is chosen by
5-fold cross-validation over training clips (:func:`lipsync.synthesis.choose_lambda`) unless
``--lam`` is given. The held-out clips are evaluated by :func:`lipsync.evaluation.evaluate_clips`
(metrics and methods documented there); ``--sweep`` adds the held-out opening correlation
and landmark error of synthesis for a range of λ and duration weights (to see what drives
the result; not used for choosing anything). Writes ``results/bench/quality.json`` (through
``python -m lipsync.bench``) and the Markdown table to ``results/bench/quality.md``.
"""

import argparse
import time
import warnings
from pathlib import Path

import numpy as np

from lipsync.bench import data_dir
from lipsync.errors import InputError


def default_data():
    return data_dir("grid_s1")


def split_clips(ids, every=10):
    """(train, test) of sorted ids: index i is held out when ``i % every == 0``."""
    ids = sorted(ids)
    return [c for i, c in enumerate(ids) if i % every], [c for i, c in enumerate(ids) if i % every == 0]


def runs_to_phones(times, labels, fps):
    """Phone intervals from per-frame labels: each frame covers [t, t + 1/fps)."""
    times = np.asarray(times, dtype=float)
    phones, start = [], 0.0
    for i, label in enumerate(labels):
        end = times[i] + 1.0 / fps
        if i + 1 == len(labels) or labels[i + 1] != label:
            phones.append((start, end, str(label)))
            start = end
    return phones


def clip_phones(clip, data, results, times, fps):
    """(phones, source) of a clip: TextGrid, labels TSV or align_grid (module docstring)."""
    from lipsync.alignment import align_grid, read_textgrid

    textgrid = results / "alignment" / f"{clip}.TextGrid"
    if textgrid.is_file():
        return read_textgrid(textgrid).phones, "textgrid"
    labels = results / "alignment" / f"{clip}.labels.tsv"
    if labels.is_file():
        import pandas as pd

        table = pd.read_csv(labels, sep="\t")
        return runs_to_phones(table["time"].to_numpy(), table["phone"].astype(str).tolist(), fps), "labels"
    return align_grid(data / "align" / f"{clip}.align", data / "video" / f"{clip}.mpg", source=clip).phones, "align_grid"


def load_clip(clip, data, results, crossmap_dir, keyshapes):
    """An EvalClip with real weights, plus the phone source."""
    from lipsync.blendfit import fit_clip, load_weights
    from lipsync.evaluation import EvalClip
    from lipsync.tracking import load_frames

    frames = load_frames(results / "frames" / f"{clip}.npz")
    times, fps = np.asarray(frames["time"], dtype=float), float(frames["fps"])
    canonical = np.asarray(frames["canonical"], dtype=float)
    canonical[~np.asarray(frames["valid"], dtype=bool)] = np.nan
    if crossmap_dir is not None:
        table, W = load_weights(crossmap_dir / f"{clip}.tsv")
        if len(W) != len(times):
            raise InputError(f"{len(W)} cross-mapped frames, the video has {len(times)}",
                             crossmap_dir / f"{clip}.tsv")
    else:
        table = fit_clip(frames, keyshapes, clip)
        W = table[[c for c in table.columns if c.startswith("w_")]].to_numpy(float)
    phones, source = clip_phones(clip, data, results, times, fps)
    return EvalClip(clip, phones, times, fps, W, canonical, float(frames["interocular"])), source


def main(argv=None):
    from lipsync.evaluation import METHODS, evaluate_clips, evaluation_markdown
    from lipsync.phonemes import PhonemeModel
    from lipsync.synthesis import DEFAULT_GRID, cross_validate_lambda, frame_phones

    parser = argparse.ArgumentParser(prog="python -m lipsync.bench quality")
    parser.add_argument("--data", type=Path, default=default_data(), help="GRID s1 folder")
    parser.add_argument("--results", type=Path, default=Path("results"))
    parser.add_argument("--crossmap-dir", type=Path, default=None,
                        help="results/crossmap/<character>: per-clip cross-mapped weights")
    parser.add_argument("--keyshapes", type=Path, default=None, help="key-shapes NPZ to use")
    parser.add_argument("--save-keyshapes", type=Path, default=None,
                        help="write the key-shapes identified here (reuse with --keyshapes)")
    parser.add_argument("--preference-factor", type=float, default=1.0,
                        help="AP preference factor of key-shapes identified here (larger: fewer)")
    parser.add_argument("--variance-floor", type=float, default=1e-3, help="PhonemeModel variance_floor")
    parser.add_argument("--every", type=int, default=10, help="hold out clip i when i %% every == 0")
    parser.add_argument("--lam", type=float, default=None, help="λ (default: 5-fold CV on training clips)")
    parser.add_argument("--duration-weight", type=float, default=0.5)
    parser.add_argument("--sweep", action="store_true", help="held-out λ / duration-weight sweep")
    args = parser.parse_args(argv)
    t_start = time.perf_counter()

    ids = [p.stem for p in sorted((args.data / "video").glob("*.mpg"))]
    if not ids:
        return {"status": "missing", "missing": [f"no GRID videos in {args.data / 'video'}"]}
    train_ids, test_ids = split_clips(ids, args.every)
    have = {c for c in ids if (args.results / "frames" / f"{c}.npz").is_file()}
    missing = []
    if args.crossmap_dir is not None:
        have &= {c for c in ids if (args.crossmap_dir / f"{c}.tsv").is_file()}
        if not args.crossmap_dir.is_dir():
            missing.append(f"no cross-mapped weights folder {args.crossmap_dir}")
    no_input = sorted(set(ids) - have)
    if no_input:
        missing.append(f"{len(no_input)} clips lack a frame NPZ"
                       + ("" if args.crossmap_dir is None else " or cross-mapped weights")
                       + f" (e.g. {', '.join(no_input[:5])}); left out")
    train_ids = [c for c in train_ids if c in have]
    test_ids = [c for c in test_ids if c in have]
    if len(train_ids) < 2 or not test_ids:
        return {"status": "missing", "missing": missing
                + [f"need frame NPZs in {args.results / 'frames'} for >= 2 training and 1 held-out clip"]}

    result = {"status": "ok", "data": str(args.data), "split": f"sorted ids, held out i % {args.every} == 0",
              "n_train": len(train_ids), "n_test": len(test_ids), "test_clips": test_ids,
              "note": "measured on a shared 2-core machine under load"}
    keyshapes, keyshape_canonical, neutral = None, None, None
    t0 = time.perf_counter()
    if args.keyshapes is not None:
        from lipsync.keyshapes import load_keyshapes

        keyshapes = load_keyshapes(args.keyshapes)
        result["keyshapes"] = str(args.keyshapes)
    elif args.crossmap_dir is None:
        from lipsync.keyshapes import KeyShapes

        keyshapes = KeyShapes(features="landmarks", preference_factor=args.preference_factor).fit(
            [args.results / "frames" / f"{c}.npz" for c in train_ids])
        result["keyshapes"] = (f"identified here on the {len(train_ids)} training clips (landmark "
                               f"features, preference_factor {args.preference_factor:g})")
        if args.save_keyshapes is not None:
            from lipsync.keyshapes import save_keyshapes

            save_keyshapes(args.save_keyshapes, keyshapes)
    if keyshapes is not None:
        keyshape_canonical, neutral = keyshapes.canonical_, keyshapes.neutral_index_
        result["K"] = int(keyshapes.n_keyshapes_)
        result["keyshapes_s"] = time.perf_counter() - t0
    else:
        missing.append("no --keyshapes: landmark metrics (lve, landmark_error, opening_corr) not computed")
    result["weights"] = ("cross-mapped: " + str(args.crossmap_dir) if args.crossmap_dir is not None
                         else "performer: NNLS key-shape weights (lipsync.blendfit), no MeshIK")

    t0 = time.perf_counter()
    clips, sources = {}, {}
    for c in train_ids + test_ids:
        clips[c], sources[c] = load_clip(c, args.data, args.results, args.crossmap_dir, keyshapes)
    result["phone_sources"] = {s: sum(v == s for v in sources.values()) for s in set(sources.values())}
    result["load_s"] = time.perf_counter() - t0

    # training frames: valid frames only, labelled at their timestamps
    train = [clips[c] for c in train_ids]
    cv_clips = []
    W_train, L_train = [], []
    for clip in train:
        labels = np.asarray(frame_phones(clip.phones, clip.fps, len(clip.times), clip.clip))
        ok = np.isfinite(clip.weights).all(axis=1)
        W_train.append(clip.weights[ok])
        L_train.append(labels[ok])
        # CV needs complete trajectories: invalid frames get the clip's nearest valid weights
        W = clip.weights.copy()
        if not ok.all():
            idx = np.flatnonzero(ok)
            W = W[idx[np.clip(np.searchsorted(idx, np.arange(len(W))), 0, len(idx) - 1)]]
        cv_clips.append((clip.phones, W, clip.fps))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = PhonemeModel(variance_floor=args.variance_floor).fit(np.vstack(W_train), np.concatenate(L_train))
    result["model"] = {"frames": int(sum(len(w) for w in W_train)), "variance_floor": args.variance_floor,
                       "phones_with_fallback": sorted(model.fallback_)}
    synth = {"duration_weight": args.duration_weight}
    if args.lam is None:
        t0 = time.perf_counter()
        def factory():
            return PhonemeModel(variance_floor=args.variance_floor)

        grid, rmse = cross_validate_lambda(cv_clips, factory, DEFAULT_GRID, 5, **synth)
        lam = float(grid[int(np.argmin(rmse))])
        result["lambda_cv"] = {"grid": grid.tolist(), "rmse": rmse.tolist(), "chosen": lam,
                               "seconds": time.perf_counter() - t0}
    else:
        lam = args.lam
    result["lambda"] = lam

    test = [clips[c] for c in test_ids]
    table = evaluate_clips(test, model, methods=METHODS, keyshape_canonical=keyshape_canonical,
                           neutral_index=neutral, lam=lam, **synth)
    result["table"] = {m: {k: (None if not np.isfinite(v) else float(v)) for k, v in row.items()}
                       for m, row in table.iterrows()}
    markdown = evaluation_markdown(table)
    result["markdown"] = markdown
    corr = table["opening_corr"]
    baselines = [m for m in ("linear", "step", "closed") if m in corr.index]
    finite = [m for m in baselines if np.isfinite(corr[m])]
    result["synthesis_beats_baselines_on_opening_corr"] = {
        m: (bool(corr["synthesis"] > corr[m]) if m in finite else None) for m in baselines}
    result["beats_every_baseline_on_opening_corr"] = bool(finite) and all(
        corr["synthesis"] > corr[m] for m in finite)
    if "closed" in baselines and "closed" not in finite:
        result["closed_opening_corr"] = "undefined (constant opening)"

    if args.sweep:
        sweep = []
        for alpha in (0.0, 0.5, 1.0):
            for lam_s in (1e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, 1.0):
                t = evaluate_clips(test, model, methods=("synthesis",), keyshape_canonical=keyshape_canonical,
                                   neutral_index=neutral, lam=lam_s, duration_weight=alpha)
                sweep.append({"lambda": lam_s, "duration_weight": alpha,
                              **{k: float(v) for k, v in t.loc["synthesis"].items()}})
        result["sweep"] = sweep
    result["missing"] = missing
    result["seconds"] = time.perf_counter() - t_start
    from lipsync.atomic import write_text

    write_text(Path("results/bench/quality.md"), f"# quality (held-out GRID s1, {len(test)} clips)\n\n"
               f"weights: {result['weights']}; λ = {lam:g}\n\n" + markdown)
    return result
