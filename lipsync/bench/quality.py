"""Benchmark: held-out animation quality of every mouth model and baseline, on a workflow run.

``python -m lipsync.bench quality [--results DIR] [--character NAME ...] [--every N]
[--config YAML]``

Runs what the workflow's train_model and evaluate rules run, on the outputs of a finished
run in ``DIR`` (default ``results``; for GRID s1 the run of ``examples/grid_s1.yaml``, see
the README): the clip ids of ``DIR/crossmap/<character>/crossmap.npz``, split as the
workflow splits them (:func:`lipsync.training.split_clips`, every ``--every``-th clip held
out, default the config's ``evaluation.hold_out_every``); every model kind fitted on the
training clips (:func:`lipsync.models.fit_model`, as the workflow fits them) with the config's ``model`` settings (``--config``, default the project's
``config.yaml``; the GRID example sets none, so the library defaults); every model and
baseline scored on the held-out clips by :func:`lipsync.evaluation.evaluate`, with the same
metric names as the report, and the character's lip error where its sculpts have iBUG-68
landmarks.

Per character it records the table, each model's learned values and the CPU seconds of its
fit and of predicting the held-out clips.

``--text`` also measures the path of ``text`` lines (:func:`text_path`): each held-out clip's
transcript is spoken by espeak-ng as the workflow speaks a text line, the TTS line's time is
mapped onto the clip's by their word boundaries (piecewise linear), and the sequence and
context models are scored on the clip with the TTS audio and with their phone-only fits
(``model.tts_audio``), beside ezzat. Writes ``results/bench/quality.json`` (through
``python -m lipsync.bench``) and the tables to ``results/bench/quality.md``. Without a
finished run in ``DIR`` it stops and says which files are missing and how to make them.
"""

import argparse
import time
from pathlib import Path

from lipsync.errors import InputError

NEEDS = ("crossmap/{character}/crossmap.npz", "keyshapes/keyshapes.npz", "characters/{character}/sculpts.npz")


def _config_models(path):
    import yaml

    doc = yaml.safe_load(Path(path).read_text(encoding="utf-8")) if path and Path(path).is_file() else {}
    doc = doc or {}
    return doc.get("model", {}) or {}, (doc.get("evaluation", {}) or {}).get("hold_out_every", 10)


def _warp(tts_words, clip_words):
    """Clip time -> TTS time anchors from the two lines' word boundaries (same words, in order)."""
    import numpy as np

    clip = [(s, e) for s, e, w in clip_words if w.lower() not in ("sil", "sp")]
    tts = [(s, e) for s, e, _ in tts_words]
    if len(clip) != len(tts) or not clip:
        return None
    x = np.array([t for pair in clip for t in pair])
    y = np.array([t for pair in tts for t in pair])
    keep = np.concatenate([[True], np.diff(x) > 1e-6])
    return x[keep], y[keep]


def text_path(clips, models, words, keyshape_canonical, neutral_index, voice="en-us"):
    """Held-out clips spoken as text lines (module docstring): ``{method: metrics}``.

    Parameters
    ----------
    clips : sequence of lipsync.evaluation.EvalClip
    models : dict
        Kind -> fitted model.
    words : dict
        Clip id -> the clip's word intervals (its transcript, timed on its audio).
    """
    import numpy as np

    from lipsync.evaluation import EvalClip, score, table_json
    from lipsync.models import Line
    from lipsync.tts import speak

    audio_kinds = [kind for kind, model in models.items() if model.get_params().get("audio")]
    predicted = {f"{kind} ({how})": [] for kind in audio_kinds for how in ("TTS audio", "phones only")}
    kept, predicted["ezzat"] = [], []
    for clip in clips:
        text = " ".join(w for _, _, w in words[clip.clip] if w.lower() not in ("sil", "sp"))
        speech = speak(text, voice=voice, source=clip.clip)
        warp = _warp(speech.words, words[clip.clip])
        if warp is None:
            continue
        line = Line(clip.clip, tuple(speech.phones), np.asarray(speech.samples, np.float32), speech.sample_rate)
        times = np.interp(clip.times, *warp)
        kept.append(EvalClip(clip.clip, line, times, clip.weights, clip.canonical, clip.interocular))
        for kind in audio_kinds:
            predicted[f"{kind} (TTS audio)"].append(models[kind].predict(line, times))
            predicted[f"{kind} (phones only)"].append(models[kind].predict(Line(line.id, line.phones), times))
        predicted["ezzat"].append(models["ezzat"].predict(line, times))
    if not kept:
        return {"clips": 0}
    table = score(kept, predicted, keyshape_canonical, neutral_index)
    return {"clips": len(kept), "methods": table_json(table)}


def _character(results, character, every, settings, text=False):
    import numpy as np

    from lipsync.crossmap import build_meshik, load_crossmap
    from lipsync.evaluation import evaluate, load_eval_clips
    from lipsync.keyshapes import load_keyshapes
    from lipsync.models import KINDS, fit_model
    from lipsync.sculpts import load_sculpts
    from lipsync.training import split_clips, training_data

    crossmap = load_crossmap(results / "crossmap" / character / "crossmap.npz")
    train, held = split_clips(list(crossmap), every)
    textgrids = {c: results / "alignment" / f"{c}.TextGrid" for c in crossmap}
    audio = {c: results / "frames" / f"{c}.wav" for c in crossmap}
    frames = {c: results / "frames" / f"{c}.npz" for c in crossmap}
    missing = [str(p) for c in crossmap for p in (textgrids[c], audio[c], frames[c]) if not p.is_file()]
    if missing:
        raise InputError(f"{len(missing)} per-clip files of the run are missing, e.g. {missing[0]}", results)
    lines, targets = training_data(train, crossmap, textgrids, audio)
    keyshapes = load_keyshapes(results / "keyshapes" / "keyshapes.npz")
    models, timing = {}, {}
    for kind in KINDS:
        t0 = time.process_time()
        models[kind] = fit_model(kind, lines, targets, keyshapes, **settings.get(kind, {}))
        timing[kind] = {"fit_cpu_s": time.process_time() - t0}
    clips = load_eval_clips(held, crossmap, frames, textgrids, audio)
    for kind, model in models.items():
        t0 = time.process_time()
        for clip in clips:
            model.predict(clip.line, clip.times)
        timing[kind]["predict_cpu_ms_per_clip"] = 1e3 * (time.process_time() - t0) / len(clips)
    sculpts = load_sculpts(results / "characters" / character / "sculpts.npz")
    extra = {}
    if len(sculpts["landmarks"]) == 68:
        extra = {"ik": build_meshik(sculpts), "lip_ids": sculpts["landmarks"][48:68],
                 "mm_per_unit": float(sculpts["meters_per_unit"]) * 1000.0}
    result = evaluate(clips, models, keyshapes.canonical_, keyshapes.neutral_index_, **extra)
    result.pop("example")
    if text:
        from lipsync.alignment import read_textgrid

        words = {c.clip: read_textgrid(textgrids[c.clip]).words for c in clips}
        result["text_path"] = text_path(clips, models, words, keyshapes.canonical_, keyshapes.neutral_index_)
    result["n_train"], result["n_held_out"] = len(lines), len(clips)
    result["timing"] = timing
    frames_total = int(sum(np.isfinite(w).all(axis=1).sum() for _, w in targets))
    result["training_frames"] = frames_total
    return result


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m lipsync.bench quality")
    parser.add_argument("--results", type=Path, default=Path("results"), help="a finished workflow run")
    parser.add_argument("--character", nargs="*", default=None,
                        help="characters to evaluate (default: every cross-mapped one)")
    parser.add_argument("--every", type=int, default=None, help="hold out clip i when i %% every == 0")
    parser.add_argument("--text", action="store_true", help="also score held-out clips spoken as text lines")
    parser.add_argument("--config", type=Path, default=Path(__file__).resolve().parents[2] / "config.yaml",
                        help="YAML whose model section sets the models (default: the project's config.yaml)")
    args = parser.parse_args(argv)
    settings, every = _config_models(args.config)
    every = args.every or every
    settings = {k: v for k, v in settings.items() if isinstance(v, dict)}
    characters = args.character
    if characters is None:
        characters = sorted(p.name for p in (args.results / "crossmap").glob("*") if p.is_dir())
    missing = [str(args.results / n.format(character=c)) for c in characters or ["<character>"] for n in NEEDS
               if not (args.results / n.format(character=c)).is_file()]
    if not characters or missing:
        return {"status": "missing", "missing": missing or [f"no cross-mapped character in {args.results / 'crossmap'}"],
                "how": "run the workflow first, e.g. the GRID example of the README (examples/grid_s1.yaml), "
                       "then pass its results folder with --results"}
    t_start = time.perf_counter()
    out = {"status": "ok", "results": str(args.results), "split": f"sorted ids, held out i % {every} == 0",
           "model_settings": settings, "characters": {}}
    markdown = []
    for character in characters:
        out["characters"][character] = doc = _character(args.results, character, every, settings, args.text)
        markdown.append(f"## {character} ({doc['n_held_out']} held-out clips)\n\n{doc['markdown']}")
    out["seconds"] = time.perf_counter() - t_start
    from lipsync.atomic import write_text

    write_text(Path("results/bench/quality.md"), "# quality: held-out clips\n\n" + "\n".join(markdown))
    return out
