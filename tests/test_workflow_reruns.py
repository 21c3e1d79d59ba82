"""Rerun semantics of the workflow: what a change makes Snakemake redo.

Each test changes one thing in the finished run of ``pipeline_fixture.pipeline_run`` (or in a
copy of it), asks Snakemake for a dry run (``-n``), reads the rules it would run from the
"Job stats" table, and puts back what it changed.
"""

import ast
import os
import re
import shutil
import textwrap
from contextlib import contextmanager
from pathlib import Path

import pytest

from pipeline_fixture import (  # noqa: F401
    BATCH_SIZE, CHARACTER, REPO, job_counts, pipeline_run, planned_jobs, run_pipeline,
)

TRAINING_RULES = {"demo_corpus", "extract_frames", "align_phonemes", "keyshapes", "fit_weights"}


@contextmanager
def restored(*paths):
    """Put the files back (bytes and times) after the block."""
    saved = [(Path(p), Path(p).read_bytes(), os.stat(p)) for p in paths]
    try:
        yield
    finally:
        for path, data, st in saved:
            path.write_bytes(data)
            os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))


def _dry(run, *args, **kwargs):
    proc = run.snakemake("-n", *args, **kwargs)
    return job_counts(proc.stdout), proc.stdout


def _config_with(run, tmp_path, **sections):
    """The fixture's config file with some top-level sections replaced."""
    import yaml

    config = yaml.safe_load(run.config.read_text())
    config.update(sections)
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))  # Snakemake compares dict params in key order
    return path


def test_touching_every_input_reruns_nothing(pipeline_run):
    run = pipeline_run
    files = [run.config, run.utterance_sheet, *run.character_yaml.parent.rglob("*")]
    for folder in ("demo", "frames", "alignment", "weights", "keyshapes", "characters", "utterances"):
        files += (run.results / folder).rglob("*")
    files = [f for f in files if f.is_file()]
    stats = {f: os.stat(f) for f in files}
    try:
        for f in files:
            os.utime(f)  # follows the cache symlinks: the cached file gets the new time
        counts, out = _dry(run)
    finally:
        for f, st in stats.items():
            os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert counts == {}, out[-3000:]
    assert "Nothing to be done" in out


def test_model_parameter_reruns_that_model_onwards_only(pipeline_run, tmp_path):
    config = _config_with(pipeline_run, tmp_path, model={"ezzat": {"lam": 0.05}})
    counts, out = _dry(pipeline_run, config_file=config)
    # only the ezzat model is refitted (the sequence model animates: animation stays); the
    # evaluation and the phoneme plot follow it; the fixture's utterances are one batch
    assert counts == {"train_model": 1, "phoneme_plot": 1, "evaluate": 1, "report": 1}, out[-3000:]
    config = _config_with(pipeline_run, tmp_path, model={"context": {"alpha": 30.0}})
    counts, out = _dry(pipeline_run, config_file=config)
    assert counts == {"train_model": 1, "evaluate": 1, "report": 1}, out[-3000:]
    config = _config_with(pipeline_run, tmp_path, model={"sequence": {"epochs": 100}})
    counts, out = _dry(pipeline_run, config_file=config)
    assert counts == {"train_model": 1, "animate": 1, "preview": 1, "evaluate": 1, "report": 1}, out[-3000:]


def test_editing_a_sculpt_reruns_crossmapping_onwards(pipeline_run):
    obj = pipeline_run.character_yaml.parent / "refined" / "keyshape_00.obj"
    with restored(obj):
        lines = obj.read_text().splitlines(keepends=True)
        k = next(i for i, line in enumerate(lines) if line.startswith("v "))
        x, y, z = (float(v) for v in lines[k].split()[1:4])
        lines[k] = f"v {x + 0.05:.6f} {y:.6f} {z:.6f}\n"
        obj.write_text("".join(lines))
        counts, out = _dry(pipeline_run)
    assert counts == {"sculpt": 1, "sculpt_request": 1, "crossmap": 1, "train_model": 3, "phoneme_plot": 1,
                      "evaluate": 1, "animate": 1, "preview": 1, "report": 1}, out[-3000:]


def test_snapshot_package_comes_first_on_the_path(pipeline_run):
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=str(pipeline_run.src))
    # from the work dir, as Snakemake and the job scripts run (python -c would put the cwd first)
    out = subprocess.run([sys.executable, "-c", "import lipsync; print(lipsync.__file__)"], env=env,
                         cwd=pipeline_run.work, capture_output=True, text=True, check=True).stdout.strip()
    assert Path(out).resolve() == (pipeline_run.src / "lipsync" / "__init__.py").resolve()


def test_editing_meshik_reruns_the_rules_that_use_it(pipeline_run):
    meshik = pipeline_run.src / "lipsync" / "meshik" / "energy.py"
    with restored(meshik):
        meshik.write_text(meshik.read_text() + "\n# an edit\n")
        counts, out = _dry(pipeline_run)
    # crossmap, evaluate and animate hash meshik; the rest follow crossmap's new output
    assert counts == {"crossmap": 1, "train_model": 3, "phoneme_plot": 1, "evaluate": 1,
                      "animate": 1, "preview": 1, "report": 1}, out[-3000:]
    assert not (set(counts) & (TRAINING_RULES | {"sculpt", "align_utterances"}))


def test_adding_an_utterance_runs_jobs_for_it_only(pipeline_run, tmp_path):
    sheet = tmp_path / "utterances.tsv"
    sheet.write_text(pipeline_run.utterance_sheet.read_text() + "line_extra\tWe will meet at the beach in June\t\t\t\n")
    config = _config_with(pipeline_run, tmp_path, utterances={"sheet": str(sheet), "batch_size": BATCH_SIZE})
    proc = pipeline_run.snakemake("-n", config_file=config)
    counts = job_counts(proc.stdout)
    # (a line of text: no source files to list)
    assert counts == {rule: 1 for rule in ("align_utterances", "animate", "preview", "report")}, proc.stdout[-3000:]
    # line_extra starts a batch of its own (see pipeline_fixture.BATCH_SIZE): only that batch runs
    jobs = [rule for rule, _ in planned_jobs(proc.stdout) if rule not in ("all", "report")]
    assert sorted(jobs) == sorted(["align_utterances_line_extra", f"animate_line_extra__{CHARACTER}",
                                   f"preview_line_extra__{CHARACTER}"]), jobs


@pytest.mark.parametrize("kind, path, rerun", [
    ("usd", "usd/{character}/line_text.usdc", ("animate", "preview", "report")),
    ("textgrid", "utterances/grid_bbaf2n.TextGrid", ("align_utterances", "animate", "preview", "report")),
])
def test_deleting_a_per_utterance_file_reruns_its_batch(pipeline_run, kind, path, rerun):
    # the report reads the batch manifests, not the files; the missing file is asked for
    deleted = pipeline_run.results / path.format(character=CHARACTER)
    with restored(deleted):
        deleted.unlink()
        counts, out = _dry(pipeline_run)
    assert counts == {rule: 1 for rule in rerun}, out[-3000:]


def test_deleting_results_restores_the_cached_rules_from_the_cache(pipeline_run, tmp_path):
    run = pipeline_run
    work = tmp_path / "work"
    shutil.copytree(run.work, work, symlinks=True, ignore=shutil.ignore_patterns("results"))
    cached = {
        "extract_frames": [f"frames/{c}.{ext}" for c in run.clips for ext in ("npz", "wav")],
        "keyshapes": ["keyshapes/keyshapes.npz", "keyshapes/keyshapes.contact_sheet.png",
                      "keyshapes/keyshapes.metrics.json"],
        "sculpt": [f"characters/{CHARACTER}/{name}" for name in ("sculpts.npz", "drafts.npz", "sculpt_sheet.png")]
        + [f"manifests/sculpts/{CHARACTER}.tsv"],
        "crossmap": [f"crossmap/{CHARACTER}/crossmap.npz", f"crossmap/{CHARACTER}/crossmap.metrics.json"],
        "align_phonemes": [f"alignment/{c}.{ext}" for c in run.clips for ext in ("TextGrid", "labels.tsv")],
        "train_model": [f"model/{CHARACTER}/{kind}.npz" for kind in ("sequence", "context", "ezzat")],
        "evaluate": [f"evaluation/{CHARACTER}/evaluation.json", f"evaluation/{CHARACTER}/evaluation.md"],
    }
    targets = [f"results/{rel}" for files in cached.values() for rel in files]
    proc = run_pipeline(run.src, work, *targets, config_file=run.config, cache_dir=run.cache)
    for rule, files in cached.items():
        for rel in files:
            assert f"output file results/{rel} from cache" in proc.stdout, (rel, proc.stdout[-4000:])
            # the clip's own entry (a cache key without the clip once gave every clip the first one's)
            assert (work / "results" / rel).read_bytes() == (run.results / rel).read_bytes(), rel
    # retrieved, not recomputed: the cached jobs' logs stay empty (Snakemake only creates them)
    logs = work / "results" / "logs"
    for log in [*(logs / "extract_frames").glob("*.log"), *(logs / "align_phonemes").glob("*.log"),
                logs / "keyshapes.log", logs / "sculpt" / f"{CHARACTER}.log", logs / "crossmap" / f"{CHARACTER}.log",
                *(logs / "train_model" / f"{CHARACTER}.{kind}.log" for kind in ("sequence", "context", "ezzat")),
                logs / "evaluate" / f"{CHARACTER}.log"]:
        assert not log.exists() or log.stat().st_size == 0, log
    assert (logs / "fit_weights.log").stat().st_size > 0  # a job that did run logs
    assert "Storing the outputs" not in proc.stdout  # nothing new stored
    # copies, not links into the cache: editing a result cannot change the cache
    assert not any(p.is_symlink() for p in (work / "results").rglob("*"))


def test_a_truncated_cache_entry_is_reported_and_recomputed(pipeline_run, tmp_path):
    # the case: the entry behind crossmap.npz cut short, results/ deleted, a rerun
    run = pipeline_run
    output = f"results/crossmap/{CHARACTER}/crossmap.npz"
    stored = re.search(rf"Stored output file {re.escape(output)} in cache as (\S+)\.$", run.stdout, flags=re.M)
    work, cache = tmp_path / "work", tmp_path / "cache"
    shutil.copytree(run.work, work, symlinks=True, ignore=shutil.ignore_patterns("results"))
    shutil.copytree(run.cache, cache)
    entry = cache / Path(stored.group(1)).name
    entry.chmod(0o644)
    entry.write_bytes(entry.read_bytes()[:1000])
    proc = run_pipeline(run.src, work, output, config_file=run.config, cache_dir=cache)
    assert f"corrupt cache entry {entry} (for {output})" in proc.stdout
    assert "rule crossmap runs again" in proc.stdout
    assert (work / output).read_bytes() == (run.results / f"crossmap/{CHARACTER}/crossmap.npz").read_bytes()
    assert entry.read_bytes() == (work / output).read_bytes()  # repaired for the next run


# ------------------------------------------------------------------ code hashes


def _rule_blocks():
    """(rule name, .smk text of its block) of every rule; rules defined per batch (``rule:``
    with ``name: f"<kind>_{...}"``) by kind."""
    for smk in sorted((REPO / "workflow" / "rules").glob("*.smk")):
        for block in re.split(r"^\s*rule\b", smk.read_text(), flags=re.M)[1:]:
            header = block.split(":", 1)[0].strip()
            yield header or re.search(r'name:\s*\n\s*f"([a-z_]+?)_\{', block).group(1), block


def _rules_and_scripts():
    """rule name -> (script file, the script its code param hashes), from the .smk files."""
    rules = {}
    for name, block in _rule_blocks():
        script = re.search(r'script:\s*\n\s*"([^"]+)"', block)
        code = re.search(r'code=code_hash\("(\w+)"\)', block)
        if script:
            path = (REPO / "workflow" / "rules" / script.group(1)).resolve()
            rules[name] = (path, code.group(1) if code else None)
    return rules


def test_rule_listing_sees_the_batch_rules():
    assert {"align_utterances", "animate", "preview", "crossmap", "report"} <= set(_rules_and_scripts())


def test_every_rule_hashes_the_code_it_runs():
    for rule, (script, hashed) in _rules_and_scripts().items():
        assert hashed == script.stem, f"rule {rule}: code=code_hash({script.stem!r}) expected, got {hashed!r}"
    # a run: block names the lipsync modules it imports
    for rule, block in _rule_blocks():
        if re.search(r"^\s*run:", block, flags=re.M):
            body = textwrap.dedent(re.split(r"^\s*run:\s*\n", block, flags=re.M)[1])
            imports = {n.module for n in ast.walk(ast.parse(body))
                       if isinstance(n, ast.ImportFrom) and n.module.startswith("lipsync")}
            named = re.search(r"code=modules_hash\(([^)]*)\)", block)
            assert named, f"rule {rule} (run: block) has no code=modules_hash(...) param"
            assert set(ast.literal_eval(f"[{named.group(1)}]")) == imports, rule
