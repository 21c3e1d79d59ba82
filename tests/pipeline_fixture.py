"""One small full run of the workflow, shared by the rule-level and the rerun tests.

The run works on a snapshot of the workflow and of the ``lipsync`` package copied into the
test's temporary folder (``<tmp>/src``; Snakemake runs with ``PYTHONPATH=<tmp>/src``, which
comes before the editable install's path entry): the code hashes the rules carry
(``lipsync.provenance.code_hash``) then stay put while the tree is edited during the test
session, and the rerun tests can edit a library module without touching the repository.

Import the fixture in a test file with ``from pipeline_fixture import pipeline_run  # noqa: F401``.
While working on the tests, ``LIPSYNC_PIPELINE_RUN=<root>`` reuses the finished run of an
earlier session (``<root>`` is the fixture's folder, e.g. ``<basetemp>/pipeline0``; the tests
restore what they change, so a run can be reused).
"""

import json
import os
import re
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
from workflow_helpers import REPO, run_snakemake

#: What the snapshot holds: the workflow and the library it imports.
# characters/: the default config's ICT head (its data through LIPSYNC_DATA, conftest)
SNAPSHOT = ("Snakefile", "config.yaml", "workflow", "profiles", "lipsync", "player", "characters")
CHARACTER = "actor"
N_SENTENCES = 3
GRID_CLIP = "bbaf2n"
#: The rules with ``cache: True`` (the between-workflow output cache).
CACHED_RULES = ("extract_frames", "align_phonemes", "keyshapes", "sculpt", "crossmap", "train_model", "evaluate")
#: Rules defined once per batch of utterances (``<kind>_<batch>[__<character>]``).
BATCH_RULES = ("sources", "align_utterances", "animate", "preview")
#: Rules defined once per batch of training clips (``<kind>_<batch>``).
CLIP_BATCH_RULES = ("extract_frames", "align_phonemes")
#: Utterances per batch in the fixture's config: its two utterances share one batch, and an
#: utterance appended as ``line_extra`` starts a batch of its own (lipsync.batches).
BATCH_SIZE = 2


@dataclass
class PipelineRun:
    """The finished run: folders, the files it was run with, its output and duration."""

    root: Path       # the test's temporary folder
    src: Path        # snapshot of the workflow + lipsync (PYTHONPATH)
    work: Path       # --directory: results/, .snakemake/
    cache: Path      # SNAKEMAKE_OUTPUT_CACHE
    config: Path
    character_yaml: Path
    utterance_sheet: Path
    clips: list
    utterances: dict  # id -> kind
    stdout: str
    seconds: float

    @property
    def results(self):
        return self.work / "results"

    def snakemake(self, *args, **kwargs):
        kwargs.setdefault("config_file", self.config)
        kwargs.setdefault("cache_dir", self.cache)
        return run_pipeline(self.src, self.work, *args, **kwargs)


def snapshot(dest):
    """Copy the workflow and the ``lipsync`` package into ``dest`` (``__pycache__`` left out)."""
    dest = Path(dest)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in SNAPSHOT:
        source = REPO / name
        if source.is_dir():
            shutil.copytree(source, dest / name, ignore=ignore)
        else:
            dest.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, dest / name)
    return dest


def run_pipeline(src, workdir, *args, config_file=None, check=True, cache_dir=None, timeout=1800, env=None):
    """Run ``snakemake`` on the snapshot's Snakefile, importing the snapshot's ``lipsync``.

    Same as :func:`workflow_helpers.run_snakemake`, with the workflow taken from ``src``
    (made by :func:`snapshot`) and ``PYTHONPATH=src``. ``env`` adds environment variables.

    Returns
    -------
    subprocess.CompletedProcess
        ``stdout`` holds stdout and stderr together.
    """
    pythonpath = os.pathsep.join([str(src)] + [p for p in [os.environ.get("PYTHONPATH")] if p])
    return run_snakemake(workdir, *args, config_file=config_file, check=check, cache_dir=cache_dir,
                         timeout=timeout, src=src, env={"PYTHONPATH": pythonpath, **(env or {})})


_STATS_ROW = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s+(\d+)\s*$")


def rule_kind(name):
    """The rule a job belongs to, with the batch and character of batch rules left out."""
    for kind in BATCH_RULES + CLIP_BATCH_RULES:
        if name.startswith(kind + "_"):
            return kind
    return name


def job_counts(output, skip=("all",), by_kind=True):
    """Rule name -> number of jobs, from the "Job stats" table Snakemake prints.

    Rules in ``skip`` (the target rule ``all``, which does no work) are left out. With
    ``by_kind``, the per-batch rules are counted under their kind (:func:`rule_kind`).
    Returns an empty dict when there is no table (nothing to be done).
    """
    counts = {}
    lines = output.splitlines()
    for start, line in enumerate(lines):
        if line.strip().startswith("Job stats:"):
            break
    else:
        return counts
    for line in lines[start + 1:]:
        if not line.strip():
            if counts:
                break
            continue
        match = _STATS_ROW.match(line)
        if match and match.group(1) not in ("total", *skip):
            name = rule_kind(match.group(1)) if by_kind else match.group(1)
            counts[name] = counts.get(name, 0) + int(match.group(2))
        elif line.strip().startswith("total"):
            break
    return counts


def planned_jobs(output):
    """(rule, wildcards) of every job in a dry run's listing (``rule NAME:`` blocks)."""
    jobs = []
    rule = None
    for line in output.splitlines():
        match = re.match(r"^(?:local)?rule (\w+):\s*$", line.strip())
        if match:
            rule = match.group(1)
            jobs.append([rule, ""])
            continue
        if rule is not None and line.strip().startswith("wildcards:"):
            jobs[-1][1] = line.strip()[len("wildcards:"):].strip()
        elif not line.strip():
            rule = None
    return [tuple(j) for j in jobs]


def _write_character(path, sculpts=None):
    lines = [
        f"name: {CHARACTER}",
        "drafting:",
        "  method: performer",
        "  subdivisions: 0",
    ]
    if sculpts:
        lines.append("sculpts: {" + ", ".join(f"{k}: {v}" for k, v in sculpts.items()) + "}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def write_character(path, sculpts=None):
    """The work dir's character YAML: performer drafting, optionally refined sculpts."""
    _write_character(Path(path), sculpts)


_RUNS = {}


@pytest.fixture(scope="session")
def pipeline_run(grid_dir, tmp_path_factory):
    """The default pipeline on 3 demo sentences, one character YAML, 2 utterances.

    Stage 1 builds the sculpt request folder; its first draft is copied as the artist's
    "refined" sculpt of key-shape 0 into the character YAML, and stage 2 runs everything
    (plus ``crossmap_table``). Each test module that imports the fixture gets its own
    copy of it, so the run is kept here and made once per session.
    """
    if "run" not in _RUNS:
        _RUNS["run"] = _make_run(grid_dir, tmp_path_factory)
    return _RUNS["run"]


def _make_run(grid_dir, tmp_path_factory):
    from lipsync.alignment import grid_transcript
    from lipsync.demo.corpus import clip_id

    clips = [clip_id(i) for i in range(N_SENTENCES)]
    reuse = os.environ.get("LIPSYNC_PIPELINE_RUN")
    if reuse:  # for working on the tests: a finished run of an earlier session (its root)
        return _finished_run(Path(reuse), clips)
    root = tmp_path_factory.mktemp("pipeline")
    src = snapshot(root / "src")
    work = root / "work"
    work.mkdir()
    cache = root / "cache"
    character_yaml = work / "chars" / CHARACTER / "character.yaml"
    write_character(character_yaml)
    sheet = work / "utterances.tsv"
    transcript = grid_transcript(grid_dir / "align" / f"{GRID_CLIP}.align")
    grid_video = grid_dir / "video" / f"{GRID_CLIP}.mpg"  # also shown beside its preview
    sheet.write_text(
        "id\ttext\taudio\ttranscript\tvideo\n"
        "line_text\tThe puppy found a bone near the fountain\t\t\t\n"
        f"grid_{GRID_CLIP}\t\t{grid_video}\t{transcript}\t{grid_video}\n"
    )
    config = work / "config.yaml"
    config.write_text(
        f"demo: {{sentences: {N_SENTENCES}}}\n"
        f"characters: ['{character_yaml}']\n"
        f"utterances: {{sheet: '{sheet}', batch_size: {BATCH_SIZE}}}\n"
        "evaluation: {hold_out_every: 3}\n"
        "preview: {enabled: true, width: 128, height: 128}\n"
    )
    start = time.perf_counter()
    stage1 = run_pipeline(src, work, f"results/characters/{CHARACTER}/sculpt_request",
                          config_file=config, cache_dir=cache)
    refined = character_yaml.parent / "refined" / "keyshape_00.obj"
    refined.parent.mkdir()
    shutil.copy(work / "results" / "characters" / CHARACTER / "sculpt_request" / "keyshape_00.obj", refined)
    write_character(character_yaml, {0: "refined/keyshape_00.obj"})
    stage2 = run_pipeline(src, work, "all", *(f"results/crossmap/{CHARACTER}/{clip}.tsv" for clip in clips),
                          config_file=config, cache_dir=cache)
    seconds = time.perf_counter() - start
    (root / "run.json").write_text(json.dumps({"seconds": seconds}))
    (root / "run.log").write_text(stage1.stdout + stage2.stdout)
    return _finished_run(root, clips)


def _finished_run(root, clips):
    work = root / "work"
    if not (work / "results" / "report.html").is_file():
        raise FileNotFoundError(f"no finished pipeline run in {root}")
    info = json.loads((root / "run.json").read_text())
    return PipelineRun(
        root=root, src=root / "src", work=work, cache=root / "cache", config=work / "config.yaml",
        character_yaml=work / "chars" / CHARACTER / "character.yaml", utterance_sheet=work / "utterances.tsv",
        clips=clips, utterances={"line_text": "text", f"grid_{GRID_CLIP}": "transcript"},
        stdout=(root / "run.log").read_text(), seconds=info["seconds"],
    )
