"""Rule-level tests of the whole workflow, one per rule, on one small full run.

The run (``pipeline_fixture.pipeline_run``): the default pipeline on the first 3 demo
sentences, a character YAML drafted from the performer with one "refined" sculpt, 2 utterances
(text, and GRID audio + transcript + video), previews at 128 x 128, every 3rd clip held out.
Numbers are checked with tolerances, never bytes.
"""

import base64
import hashlib
import json
import re

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pipeline_fixture import BATCH_RULES, CHARACTER, job_counts, pipeline_run, rule_kind  # noqa: F401

FPS = 30.0  # synthesis.fps default
DEMO_FPS = 25.0


def _frames(run, clip):
    with np.load(run.results / "frames" / f"{clip}.npz") as npz:
        return {k: npz[k] for k in npz.files}


def _keyshapes(run):
    from lipsync.keyshapes import load_keyshapes

    return load_keyshapes(run.results / "keyshapes" / "keyshapes.npz")


def _png_ok(path):
    import cv2

    image = cv2.imread(str(path))
    assert image is not None, f"{path} does not decode"
    assert image.shape[0] > 16 and image.shape[1] > 16
    return image


def test_run_went_through_every_rule(pipeline_run):
    print(f"\nfull pipeline run: {pipeline_run.seconds:.0f} s")
    ran = {rule_kind(line.split()[-1].rstrip(":")) for line in pipeline_run.stdout.splitlines()
           if re.match(r"^(local)?rule \w+:$", line.strip())}
    assert ran >= {"demo_corpus", "extract_frames", "align_phonemes", "keyshapes", "fit_weights", "sculpt",
                   "sculpt_request",
                   "crossmap", "crossmap_table", "train_model", "phoneme_plot", "sources",
                   "align_utterances", "animate", "preview", "evaluate", "report"}


def test_utterances_ran_as_one_batch(pipeline_run):
    # the fixture's two utterances share a batch: one job per batch rule, one log each
    ran = [line.strip().split()[-1].rstrip(":") for line in pipeline_run.stdout.splitlines()
           if re.match(r"^(local)?rule \w+:$", line.strip())]
    batch_jobs = sorted(rule for rule in ran if rule_kind(rule) in BATCH_RULES)
    batch = "line_text"
    assert batch_jobs == sorted([f"sources_{batch}", f"align_utterances_{batch}", f"animate_{batch}__{CHARACTER}",
                                 f"preview_{batch}__{CHARACTER}"]), batch_jobs
    from lipsync.batches import read_manifest

    # the alignment job reads its audio through a list of the batch's source files
    sources = read_manifest(pipeline_run.results / "manifests" / "sources" / f"{batch}.tsv")
    assert list(sources) == ["grid_bbaf2n.audio"] and sources["grid_bbaf2n.audio"]["file"].endswith("bbaf2n.mpg")

    # each batch job hands its files to the next through a manifest with their digests
    aligned = read_manifest(pipeline_run.results / "manifests" / "align" / f"{batch}.tsv")
    animated = read_manifest(pipeline_run.results / "manifests" / "animate" / CHARACTER / f"{batch}.tsv")
    assert list(aligned) == list(animated) == list(pipeline_run.utterances)
    assert animated["line_text"]["usd"].endswith(f"usd/{CHARACTER}/line_text.usdc")
    # the jobs that are not cached write Snakemake benchmark files (wall time, memory)
    for bench in (f"align_utterances/{batch}", f"animate/{CHARACTER}/{batch}", f"preview/{CHARACTER}/{batch}",
                  f"sculpt_request/{CHARACTER}", "fit_weights", "report"):
        header, row = (pipeline_run.results / "benchmarks" / f"{bench}.tsv").read_text().splitlines()[:2]
        assert header.split("\t")[0] == "s" and float(row.split("\t")[0]) > 0, bench
    logs = pipeline_run.results / "logs"
    text = (logs / "animate" / CHARACTER / f"{batch}.log").read_text()
    assert all(utt in text for utt in pipeline_run.utterances), text


def test_demo_corpus(pipeline_run):
    from lipsync.alignment import tokenize
    from lipsync.demo.sentences import TRAINING
    from lipsync.sheets import read_training_sheet

    demo = pipeline_run.results / "demo"
    lines = (demo / "MANIFEST.sha256").read_text().splitlines()
    listed = {}
    for line in lines:
        digest, name = line.split(maxsplit=1)
        listed[name.strip().lstrip("*")] = digest
    for clip in pipeline_run.clips:
        assert f"video/{clip}.mp4" in listed
    for name, digest in listed.items():
        assert hashlib.sha256((demo / name).read_bytes()).hexdigest() == digest, name
    clips = read_training_sheet(demo / "train.tsv")
    assert [c.clip for c in clips] == pipeline_run.clips
    for clip, sentence in zip(clips, TRAINING):
        assert tokenize(clip.transcript) == tokenize(sentence)
        assert clip.video.is_file()


def test_extract_frames(pipeline_run):
    import soundfile as sf

    seen = []
    for clip in pipeline_run.clips:
        frames = _frames(pipeline_run, clip)
        T = len(frames["time"])
        assert T > 25
        assert frames["landmarks"].shape == (T, 478, 3)
        assert frames["canonical"].shape == (T, 478, 3)
        assert frames["mouth_crop"].shape == (T, 48, 96) and frames["mouth_crop"].dtype == np.uint8
        assert frames["valid"].shape == (T,) and frames["valid"].mean() > 0.95
        assert_allclose(np.diff(frames["time"]), 1 / DEMO_FPS, atol=1e-3)
        info = sf.info(str(pipeline_run.results / "frames" / f"{clip}.wav"))
        assert info.samplerate == 16000 and info.channels == 1
        assert abs(info.duration - T / DEMO_FPS) < 0.2
        seen.append(frames["canonical"][frames["valid"]].mean(axis=0))
    # every clip its own frames (a cache mix-up once gave all clips the first one's)
    for a in range(len(seen)):
        for b in range(a + 1, len(seen)):
            assert not np.allclose(seen[a], seen[b])


def test_align_phonemes(pipeline_run):
    from praatio import textgrid

    from lipsync.alignment import read_textgrid, tokenize
    from lipsync.demo.sentences import TRAINING

    transcripts = dict(zip(pipeline_run.clips, TRAINING))
    for clip in pipeline_run.clips:
        path = pipeline_run.results / "alignment" / f"{clip}.TextGrid"
        tg = textgrid.openTextgrid(str(path), includeEmptyIntervals=False)
        assert list(tg.tierNames) == ["words", "phones"]
        alignment = read_textgrid(path)
        words = [w.lower() for _, _, w in alignment.words]
        expected = tokenize(transcripts[clip])
        assert _is_subsequence(words, expected) and len(words) >= len(expected) - 1, (words, expected)
        labels = (pipeline_run.results / "alignment" / f"{clip}.labels.tsv").read_text().splitlines()
        assert labels[0] == "frame\ttime\tphone"
        assert len(labels) - 1 == len(_frames(pipeline_run, clip)["time"])
        assert {row.split("\t")[2] for row in labels[1:]} - {"sil"}


def _is_subsequence(part, whole):
    it = iter(whole)
    return all(any(w == x for x in it) for w in part)


def test_align_phonemes_keeps_every_word(pipeline_run):
    from lipsync.alignment import read_textgrid, tokenize
    from lipsync.demo.sentences import TRAINING

    for clip, sentence in zip(pipeline_run.clips, TRAINING):
        alignment = read_textgrid(pipeline_run.results / "alignment" / f"{clip}.TextGrid")
        assert [w.lower() for _, _, w in alignment.words] == tokenize(sentence), clip


def test_keyshapes(pipeline_run):
    ks = _keyshapes(pipeline_run)
    K = ks.n_keyshapes_
    assert K >= 2
    assert ks.canonical_.shape == (K, 478, 3)
    assert set(ks.clip_.astype(str)) <= set(pipeline_run.clips)
    assert 0 <= ks.neutral_index_ < K
    assert ks.cluster_size_.sum() == sum(_frames(pipeline_run, c)["valid"].sum() for c in pipeline_run.clips)
    _png_ok(pipeline_run.results / "keyshapes" / "keyshapes.contact_sheet.png")
    metrics = json.loads((pipeline_run.results / "keyshapes" / "keyshapes.metrics.json").read_text())
    for key in ("features", "preference", "neutral_index", "ap"):
        assert key in metrics
    assert metrics["neutral_index"] == ks.neutral_index_


def test_fit_weights(pipeline_run):
    from lipsync.blendfit import load_weights

    K = _keyshapes(pipeline_run).n_keyshapes_
    for clip in pipeline_run.clips:
        table, W = load_weights(pipeline_run.results / "weights" / f"{clip}.tsv")
        assert list(table.columns) == ["frame", "time", *[f"w_{i}" for i in range(K)], "residual", "relative_error"]
        frames = _frames(pipeline_run, clip)
        assert len(table) == len(frames["time"])
        valid = frames["valid"]
        assert np.isfinite(W[valid]).all() and (W[valid] >= 0).all()
        assert np.median(table["relative_error"][valid]) < 1.0


def test_sculpt(pipeline_run):
    from lipsync.sculpts import load_sculpts

    K = _keyshapes(pipeline_run).n_keyshapes_
    folder = pipeline_run.results / "characters" / CHARACTER
    sculpts = load_sculpts(folder / "sculpts.npz")
    assert sculpts["sculpts"].shape == (K, 468, 3)
    assert sculpts["faces"].shape == (852, 3)
    assert sculpts["rest"].shape == (468, 3)
    assert str(sculpts["name"]) == CHARACTER
    assert sculpts["refined"].tolist() == [True] + [False] * (K - 1)
    request = folder / "sculpt_request"
    objs = sorted(p.name for p in request.glob("*.obj"))
    assert objs == [f"keyshape_{k:02d}.obj" for k in range(K)]
    assert (request / "README.md").stat().st_size > 0
    _png_ok(folder / "sculpt_sheet.png")
    # the refined sculpt 0 is the draft the fixture copied: same vertices
    refined = np.array([[float(x) for x in line.split()[1:4]]
                        for line in (pipeline_run.character_yaml.parent / "refined" / "keyshape_00.obj")
                        .read_text().splitlines() if line.startswith("v ")])
    assert_allclose(sculpts["sculpts"][0], refined, atol=1e-4)


def test_crossmap(pipeline_run):
    from lipsync.crossmap import FIELDS, load_crossmap

    K = _keyshapes(pipeline_run).n_keyshapes_
    folder = pipeline_run.results / "crossmap" / CHARACTER
    crossmap = load_crossmap(folder / "crossmap.npz")
    assert list(crossmap) == pipeline_run.clips
    for clip, data in crossmap.items():
        T = len(_frames(pipeline_run, clip)["time"])
        assert set(data) == {"time", *FIELDS}
        assert data["weights"].shape == (T, K)
        assert np.isfinite(data["weights"][data["valid"]]).all()
        assert data["valid"].mean() > 0.95
    metrics = json.loads((folder / "crossmap.metrics.json").read_text())
    assert metrics["frames"] == sum(int(d["valid"].sum()) for d in crossmap.values())
    # the performer's sculpts span the tracked mouths: control targets are met closely
    assert metrics["control_error_median_rel_mouth"] < 0.02
    assert metrics["control_error_p95_rel_mouth"] < 0.1


def test_crossmap_table(pipeline_run):
    import pandas as pd

    from lipsync.crossmap import load_crossmap

    clip = pipeline_run.clips[0]
    data = load_crossmap(pipeline_run.results / "crossmap" / CHARACTER / "crossmap.npz")[clip]
    table = pd.read_csv(pipeline_run.results / "crossmap" / CHARACTER / f"{clip}.tsv", sep="\t")
    K = data["weights"].shape[1]
    assert list(table.columns) == ["frame", "time", "valid", *[f"w_{i}" for i in range(K)],
                                   "iterations", "control_error", "nnls_change"]
    assert len(table) == len(data["time"])
    assert_allclose(table[[f"w_{i}" for i in range(K)]].to_numpy(float), data["weights"], rtol=1e-7, atol=1e-9)


def test_train_model(pipeline_run):
    from lipsync.models import KINDS, load_model

    K = _keyshapes(pipeline_run).n_keyshapes_
    folder = pipeline_run.results / "model" / CHARACTER
    held_out = json.loads((pipeline_run.results / "evaluation" / CHARACTER / "evaluation.json").read_text())[
        "held_out_clips"]
    for kind in KINDS:
        model = load_model(folder / f"{kind}.npz")
        assert model.kind == kind and model.n_weights_ == K
        # fitted on the training clips only: the held-out one never reached fit
        assert model.n_clips_ == len(pipeline_run.clips) - len(held_out) == 2
    ezzat = load_model(folder / "ezzat.npz")
    assert ezzat.lam_ in ezzat.cv_results_["lam"] and ezzat.offset_ in ezzat.cv_results_["offset"]
    assert np.isfinite(ezzat.cv_results_["rmse"]).all()
    _png_ok(folder / "phonemes.png")


def test_align_utterances(pipeline_run):
    import soundfile as sf

    from lipsync.alignment import read_textgrid

    for utt, kind in pipeline_run.utterances.items():
        alignment = read_textgrid(pipeline_run.results / "utterances" / f"{utt}.TextGrid")
        assert {p for _, _, p in alignment.phones} - {"sil"}
        info = sf.info(str(pipeline_run.results / "utterances" / f"{utt}.wav"))
        assert info.channels == 1
        assert abs(info.duration - alignment.duration) <= 1 / FPS + 1e-6
        if kind == "transcript":  # the GRID clip's audio track: 3 s
            assert abs(info.duration - 3.0) < 0.1
            assert [w.lower() for _, _, w in alignment.words] == "bin blue at f two now".split()


def _trajectory(run, utt):
    with np.load(run.results / "trajectories" / CHARACTER / f"{utt}.npz") as npz:
        return {k: npz[k] for k in npz.files}


def test_animate_trajectories(pipeline_run):
    from lipsync.alignment import read_textgrid

    K = _keyshapes(pipeline_run).n_keyshapes_
    for utt in pipeline_run.utterances:
        traj = _trajectory(pipeline_run, utt)
        W = traj["weights"]
        duration = read_textgrid(pipeline_run.results / "utterances" / f"{utt}.TextGrid").duration
        assert W.ndim == 2 and W.shape[1] == K
        assert abs(len(W) - duration * FPS) <= 1
        assert float(traj["fps"]) == FPS and str(traj["model"]) == "sequence"
        assert_allclose(traj["time"], np.arange(len(W)) / FPS)
        assert np.isfinite(W).all()


def test_animate_usd(pipeline_run):
    from lipsync.usd_export import check_usd, read_metadata, read_points

    for utt in pipeline_run.utterances:
        usd = pipeline_run.results / "usd" / CHARACTER / f"{utt}.usdc"
        assert check_usd(usd) == []
        points = read_points(usd)
        T = len(_trajectory(pipeline_run, utt)["weights"])
        assert points.shape == (T, 468, 3)
        assert np.isfinite(points).all()
        meta = read_metadata(usd)
        assert meta["fps"] == FPS and meta["end"] - meta["start"] + 1 == T
        assert meta["custom"]["utterance"] == utt
        assert meta["audio"] is not None and (usd.parent / meta["audio"]).is_file()


def test_animate_weight_exports(pipeline_run):
    from lipsync.weights_export import read_weights_csv, read_weights_json

    for utt in pipeline_run.utterances:
        W = _trajectory(pipeline_run, utt)["weights"]
        folder = pipeline_run.results / "weights_export" / CHARACTER
        times, frames, csv_W, names = read_weights_csv(folder / f"{utt}.csv")
        assert_allclose(csv_W, W, atol=1e-6)
        assert_allclose(times, np.arange(len(W)) / FPS, atol=1e-6)
        assert frames.tolist() == list(range(len(W)))
        json_W, json_names, fps, start = read_weights_json(folder / f"{utt}.json")
        assert_allclose(json_W, W, atol=1e-6)
        assert json_names == names and len(names) == W.shape[1] and fps == FPS and start == 0


def test_preview(pipeline_run):
    import av

    for utt in pipeline_run.utterances:
        T = len(_trajectory(pipeline_run, utt)["weights"])
        with av.open(str(pipeline_run.results / "preview" / CHARACTER / f"{utt}.mp4")) as container:
            assert len(container.streams.video) == 1 and len(container.streams.audio) == 1
            video, audio = container.streams.video[0], container.streams.audio[0]
            # the GRID line has its real video (360 x 288, scaled to 160 x 128) to the left
            width = 160 + 128 if utt.startswith("grid_") else 128
            assert (video.codec_context.width, video.codec_context.height) == (width, 128)
            n_video = sum(1 for _ in container.decode(video=0))
        with av.open(str(pipeline_run.results / "preview" / CHARACTER / f"{utt}.mp4")) as container:
            samples = sum(f.samples for f in container.decode(audio=0))
            rate = container.streams.audio[0].rate
        assert abs(n_video - T) <= 1
        assert abs(samples / rate - T / FPS) <= 1 / FPS + 0.05  # AAC priming/padding


def test_preview_beside_the_real_video(pipeline_run, grid_dir):
    """The left panel follows the real clip in time: 30 fps frames show the 25 fps video."""
    import av
    import cv2

    from lipsync.video import read_video

    _, real, _ = read_video(grid_dir / "video" / "bbaf2n.mpg")
    with av.open(str(pipeline_run.results / "preview" / CHARACTER / "grid_bbaf2n.mp4")) as container:
        shown = [f.to_ndarray(format="rgb24")[:, :160] for f in container.decode(video=0)]
    small = np.stack([cv2.resize(f, (160, 128), interpolation=cv2.INTER_AREA) for f in real]).astype(float)
    moving = small.std(axis=0).mean(axis=-1) >= np.quantile(small.std(axis=0).mean(axis=-1), 0.9)
    gaps = []
    for t in range(0, len(shown), 5):
        errors = np.abs(small[:, moving] - shown[t][moving]).mean(axis=(1, 2))  # 0-255 levels
        expected = min(round(t * DEMO_FPS / FPS), len(real) - 1)
        # the frame nearest in time matches as well as any (the still start has many alike),
        # up to the encoder's loss; frames far off in time do not
        assert errors[expected] < 10.0 and errors[expected] <= errors.min() + 1.0, t
        far = np.abs(np.arange(len(real)) - expected) >= 15
        gaps.append(errors[far].min() - errors[expected])
    assert np.median(gaps) > 2.0


def test_evaluate(pipeline_run):
    from lipsync.evaluation import BASELINES, METRICS

    folder = pipeline_run.results / "evaluation" / CHARACTER
    doc = json.loads((folder / "evaluation.json").read_text())
    assert doc["character"] == CHARACTER
    assert doc["held_out_clips"] == [pipeline_run.clips[0]]
    assert list(doc["methods"]) == ["sequence", "context", "ezzat", *BASELINES]
    for method, row in doc["methods"].items():
        assert set(METRICS) <= set(row) and any(v is not None for v in row.values()), method
    assert all(doc["models"][kind]["learned"]["n_clips_"] == 2 for kind in ("sequence", "context", "ezzat"))
    assert doc["example"]["clip"] == pipeline_run.clips[0]
    assert (folder / "evaluation.md").read_text().count("|") > 10


def test_evaluate_lines_scores_the_animated_held_out_clip(pipeline_run, tmp_path):
    """A held-out clip animated as a line (its own audio and transcript) is scored against its video."""
    import shutil

    import yaml

    from pipeline_fixture import run_pipeline

    run = pipeline_run
    work = tmp_path / "work"
    shutil.copytree(run.work, work, symlinks=True)
    clip = run.clips[0]                                   # the held-out clip (hold_out_every: 3)
    transcript = (run.results / "demo" / "transcripts" / f"{clip}.txt").read_text().strip()
    sheet = work / "utterances.tsv"
    sheet.write_text(run.utterance_sheet.read_text()
                     + f"{clip}\t\t{work / 'results' / 'demo' / 'video' / f'{clip}.mp4'}\t{transcript}\t\n")
    config = yaml.safe_load(run.config.read_text())
    config["utterances"]["sheet"] = str(sheet)
    (work / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    target = f"results/evaluation/{CHARACTER}/lines.json"
    proc = run_pipeline(run.src, work, target, config_file=work / "config.yaml", cache_dir=run.cache)
    assert "evaluate_lines" in proc.stdout
    doc = json.loads((work / target).read_text())
    assert doc["lines"] == [clip] and list(doc["methods"]) == ["sequence (workflow)", "measured"]
    row = doc["methods"]["sequence (workflow)"]
    assert row["weight_rmse"] > 0 and -1 <= row["opening_corr"] <= 1
    assert doc["methods"]["measured"]["weight_rmse"] == 0


def test_report(pipeline_run):
    import cv2

    report = pipeline_run.results / "report.html"
    html = report.read_text()
    images = re.findall(r'<img[^>]*\ssrc="([^"]*)"', html)
    assert len(images) >= 4  # contact sheet, sculpt sheet, phoneme plot, trajectories
    for src in images:
        assert src.startswith("data:image/png;base64,")
        image = cv2.imdecode(np.frombuffer(base64.b64decode(src.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
        assert image is not None
    from urllib.parse import unquote

    links = re.findall(r'<(?:a|video)[^>]*\s(?:href|src)="([^"]*)"', html)
    links = [link for link in links if not link.startswith("#")]
    assert links
    for link in links:
        assert "://" not in link and not link.startswith("/"), link
        assert (report.parent / unquote(link)).is_file(), link
    for utt in pipeline_run.utterances:
        assert f"usd/{CHARACTER}/{utt}.usdc" in html and f"preview/{CHARACTER}/{utt}.mp4" in html


def test_dry_run_after_the_run_has_nothing_to_do(pipeline_run):
    proc = pipeline_run.snakemake("-n")
    assert "Nothing to be done" in proc.stdout, proc.stdout[-3000:]
    assert job_counts(proc.stdout) == {}
