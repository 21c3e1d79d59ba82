"""The benchmark runner fails fast and clearly when its inputs are missing (it once hung)."""

import subprocess
import sys

import pytest


def test_keyshapes_benchmark_without_frames_stops_with_a_message(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "lipsync.bench", "keyshapes", "--frames", str(tmp_path),
                           "--sections", "scale"], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          text=True, timeout=120)
    assert proc.returncode != 0
    assert f"no frame NPZ files in {tmp_path}" in proc.stdout and "lipsync.bench frontend" in proc.stdout


def test_scale_section_fails_with_its_worker_message(tmp_path):
    from lipsync.bench.keyshapes import scale_section

    with pytest.raises(SystemExit, match=f"no frame NPZ files in {tmp_path}"):
        scale_section(str(tmp_path), [100], {"preference_factor": 30.0})


def test_all_makes_the_frame_files_first_on_a_fresh_clone(tmp_path, monkeypatch, grid_dir, ict_dir):
    from lipsync.bench.__main__ import _with_inputs

    monkeypatch.chdir(tmp_path)
    plan = _with_inputs([("frontend", []), ("keyshapes", []), ("usd", [])])
    assert plan == [("frontend", ["--clips", "0", "--out", "results/frames"]), ("keyshapes", []), ("usd", [])]
    (tmp_path / "results" / "frames").mkdir(parents=True)
    (tmp_path / "results" / "frames" / "clip.npz").write_bytes(b"")
    assert _with_inputs([("frontend", []), ("keyshapes", [])]) == [("frontend", []), ("keyshapes", [])]


def test_all_stops_at_once_without_the_shared_data(tmp_path, monkeypatch):
    from lipsync.bench.__main__ import _with_inputs

    monkeypatch.setenv("LIPSYNC_DATA", str(tmp_path / "nowhere"))
    with pytest.raises(SystemExit, match="set LIPSYNC_DATA"):
        _with_inputs([("frontend", [])])


def test_crossmap_benchmark_without_a_finished_run_stops_with_a_message(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "lipsync.bench", "crossmap", "--results", str(tmp_path)],
                          cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=120)
    assert proc.returncode != 0
    assert f"missing {tmp_path}/characters/ict_facekit/sculpts.npz, {tmp_path}/weights/*.tsv" in proc.stdout
    assert "examples/grid_s1.yaml" in proc.stdout
    assert not (tmp_path / "results" / "bench" / "crossmap.json").exists()


def test_all_leaves_the_crossmap_benchmark_out_without_a_finished_run(tmp_path, monkeypatch, grid_dir, ict_dir):
    from lipsync.bench.__main__ import _with_inputs

    monkeypatch.chdir(tmp_path)
    (tmp_path / "results" / "frames").mkdir(parents=True)
    (tmp_path / "results" / "frames" / "clip.npz").write_bytes(b"")
    assert _with_inputs([("meshik", []), ("crossmap", []), ("usd", [])]) == [("meshik", []), ("usd", [])]
    (tmp_path / "results" / "weights").mkdir()
    (tmp_path / "results" / "weights" / "clip.tsv").write_text("frame\tw_0\n")
    (tmp_path / "results" / "characters" / "ict_facekit").mkdir(parents=True)
    (tmp_path / "results" / "characters" / "ict_facekit" / "sculpts.npz").write_bytes(b"")
    assert _with_inputs([("crossmap", [])]) == [("crossmap", [])]
