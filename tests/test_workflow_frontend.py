"""Rule-level tests of the front-end: config validation, extract_frames, align_phonemes.

Each test runs the real Snakefile in a temporary folder on a small sheet of GRID clips.
"""

import shutil

import numpy as np
import pytest

from lipsync.sheets import write_grid_sheet
from workflow_helpers import run_snakemake


@pytest.fixture(scope="module")
def two_clip_run(grid_dir, tmp_path_factory):
    work = tmp_path_factory.mktemp("frontend")
    sheet = work / "train.tsv"
    write_grid_sheet(grid_dir, sheet, clips=2)
    clips = [line.split("\t")[0] for line in sheet.read_text().splitlines()[1:]]
    config = work / "config.yaml"
    config.write_text(f"training:\n  sheet: {sheet}\n")
    targets = [f"results/alignment/{c}.{ext}" for c in clips for ext in ("TextGrid", "labels.tsv")]
    run_snakemake(work, *targets, config_file=config)
    return work, clips, config


def test_dry_run_lists_the_jobs(two_clip_run):
    work, clips, config = two_clip_run
    proc = run_snakemake(work, "-n", config_file=config)
    for rule in ("keyshapes", "crossmap", "animate_novel_01__performer", "report"):
        assert rule in proc.stdout


def test_config_breaking_the_schema_names_the_key(tmp_path):
    config = tmp_path / "bad.yaml"
    config.write_text("tracking:\n  max_gap: -1\n")
    proc = run_snakemake(tmp_path, "-n", config_file=config, check=False)
    assert proc.returncode != 0
    assert "max_gap" in proc.stdout and "minimum" in proc.stdout


@pytest.mark.parametrize("value", ["-0.1", ".nan", ".inf"])
def test_crossmap_regularisation_negative_or_not_finite_is_rejected(tmp_path, value):
    config = tmp_path / "bad.yaml"
    config.write_text(f"crossmap:\n  regularisation: {value}\n")
    proc = run_snakemake(tmp_path, "-n", config_file=config, check=False)
    assert proc.returncode != 0
    assert "regularisation" in proc.stdout


def test_unknown_config_key_is_rejected(tmp_path):
    config = tmp_path / "bad.yaml"
    config.write_text("trackng:\n  max_gap: 2\n")
    proc = run_snakemake(tmp_path, "-n", config_file=config, check=False)
    assert proc.returncode != 0
    assert "trackng" in proc.stdout


def test_text_lines_the_run_voice_cannot_say_stop_the_run_naming_the_line(tmp_path):
    sheet = tmp_path / "lines.tsv"
    sheet.write_text("id\ttext\nhello\tHello there\nprivet\tПривет, как дела?\n", encoding="utf-8")
    config = tmp_path / "config.yaml"
    config.write_text(f"utterances: {{sheet: '{sheet}'}}\n")
    proc = run_snakemake(tmp_path, "-n", config_file=config, check=False)
    assert proc.returncode != 0
    assert "lines.tsv: line 3: utterance 'privet': the voice 'en-us'" in proc.stdout
    # the run's voice (utterances.voice) reads it
    config.write_text(f"utterances: {{sheet: '{sheet}', voice: ru}}\n")
    assert "This was a dry-run" in run_snakemake(tmp_path, "-n", config_file=config).stdout


def test_extract_frames_outputs(two_clip_run):
    work, clips, _ = two_clip_run
    for clip in clips:
        with np.load(work / "results" / "frames" / f"{clip}.npz") as frames:
            T = len(frames["time"])
            assert T == 75
            assert frames["landmarks"].shape == (T, 478, 3)
            assert frames["canonical"].shape == (T, 478, 3)
            assert frames["mouth_crop"].shape == (T, 48, 96)
            assert frames["valid"].mean() > 0.95
        assert (work / "results" / "frames" / f"{clip}.wav").stat().st_size > 16000 * 2 * 2
    # one job per content-defined batch of clips, logging every clip
    from lipsync.batches import batch_items

    for batch, members in batch_items(clips, 20).items():
        text = (work / "results" / "logs" / "extract_frames" / f"{batch}.log").read_text()
        assert all(clip in text for clip in members)


def test_align_phonemes_outputs(two_clip_run):
    from lipsync.alignment import read_textgrid

    work, clips, _ = two_clip_run
    for clip in clips:
        alignment = read_textgrid(work / "results" / "alignment" / f"{clip}.TextGrid")
        assert [w for _, _, w in alignment.words] == _grid_words(clip)
        labels = (work / "results" / "alignment" / f"{clip}.labels.tsv").read_text().splitlines()
        assert labels[0] == "frame\ttime\tphone" and len(labels) == 76
        assert {line.split("\t")[2] for line in labels[1:]} - {"sil"}


def _grid_words(clip):
    from conftest import GRID_DIR
    from lipsync.alignment import grid_transcript

    return grid_transcript(GRID_DIR / "align" / f"{clip}.align").split()


def test_truncated_video_fails_cleanly(grid_dir, tmp_path):
    video = sorted((grid_dir / "video").glob("*.mpg"))[0]
    broken = tmp_path / "broken.mpg"
    data = video.read_bytes()
    broken.write_bytes(data[: len(data) // 3])
    sheet = tmp_path / "train.tsv"
    sheet.write_text(f"clip\tvideo\ttranscript\nbroken\t{broken}\tbin blue\n")
    config = tmp_path / "config.yaml"
    config.write_text(f"training:\n  sheet: {sheet}\n")
    proc = run_snakemake(tmp_path, "results/frames/broken.npz", config_file=config, check=False)
    assert proc.returncode != 0
    assert "broken.mpg" in proc.stdout
    assert not (tmp_path / "results" / "frames" / "broken.npz").exists()
    assert not (tmp_path / "results" / "frames" / "broken.wav").exists()


def test_unsafe_clip_id_in_sheet_is_rejected(grid_dir, tmp_path):
    video = sorted((grid_dir / "video").glob("*.mpg"))[0]
    shutil.copy(video, tmp_path / "v.mpg")
    sheet = tmp_path / "train.tsv"
    sheet.write_text("clip\tvideo\ttranscript\n../x\tv.mpg\tbin blue\n")
    config = tmp_path / "config.yaml"
    config.write_text(f"training:\n  sheet: {sheet}\n")
    proc = run_snakemake(tmp_path, "-n", config_file=config, check=False)
    assert proc.returncode != 0
    assert "'../x'" in proc.stdout and "train.tsv" in proc.stdout


def test_gltf_outputs_follow_the_config(tmp_path):
    on = run_snakemake(tmp_path, "-n", "--printshellcmds")
    assert "results/gltf/performer/novel_01.glb" in on.stdout and "results/report_files/player.js" in on.stdout
    config = tmp_path / "off.yaml"
    config.write_text("export:\n  gltf: false\n")
    off = run_snakemake(tmp_path, "-n", "--printshellcmds", config_file=config)
    assert "results/gltf/" not in off.stdout and "report_files" not in off.stdout


def test_report_without_the_built_player_fails_cleanly(tmp_path):
    from pipeline_fixture import run_pipeline, snapshot

    src = snapshot(tmp_path / "src")
    shutil.rmtree(src / "player" / "dist")
    (tmp_path / "work").mkdir()
    proc = run_pipeline(src, tmp_path / "work", "-n", check=False)
    assert proc.returncode != 0
    assert "the report's 3D player is not built" in proc.stdout and "make env" in proc.stdout
