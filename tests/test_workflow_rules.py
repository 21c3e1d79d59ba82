"""Rule-level tests: every rule of the workflow run alone, on one job's inputs.

For each kind of rule (``RULES``; the per-batch rules ``<kind>_<batch>[__<character>]`` count
as their kind) the test takes one job of the finished fixture run
(``pipeline_fixture.pipeline_run``), in the manner of Snakemake's ``--generate-unit-tests``:

1. the job (rule name, inputs, outputs, log) comes from the records Snakemake kept of the
   fixture run (``.snakemake/metadata``: one record per output file, naming the rule, the
   inputs and a job hash that groups the outputs of one job);
2. exactly that job's input files are copied (read-only) into a fresh work folder, with the
   files a batch manifest (``lipsync.batches``) lists, since a batch job reads those through
   its manifest; the config file, the utterance sheet and the character YAML, which the
   Snakefile reads while it is parsed, are copied too (paths into the fixture's work folder
   rewritten). Inputs outside the fixture's work folder (the GRID clip the utterance sheet
   names) are real read-only data and stay where they are;
3. Snakemake runs on the fixture's snapshot of the workflow (``run_pipeline``: same code
   hashes), with the job's outputs as targets and ``--allowed-rules <rule>``. That alone does
   not hold back upstream rules: an input named as ``rules.<name>.output`` brings its
   producer into the DAG whatever ``--allowed-rules`` says, and it would run if one of its
   inputs looked newer than its outputs. So every staged file gets one modification time
   (``STAGED_MTIME``), and the test checks that the job stats list exactly the one job.
   ``SNAKEMAKE_OUTPUT_CACHE`` is an empty folder of the test's, so a cached rule really runs:
   every output is moved *to* the cache, none is fetched from it, and all are newer than
   the staged inputs;
4. the new outputs are compared with the fixture's, with tolerances, never bytes:
   NPZ arrays with ``assert_allclose`` (``FLOAT_TOL``, ``FLOAT32_TOL``; integers, booleans and
   strings exactly), TSV/CSV column by column (numbers with ``TABLE_TOL``), JSON recursively
   (numbers with ``FLOAT_TOL``; timing keys, ``VOLATILE_KEY``, left out), USD through
   ``lipsync.usd_export.read_points`` / ``read_metadata``, TextGrids interval by interval
   (labels exactly, times within ``TIME_TOL`` s), WAV samples within ``AUDIO_TOL``, PNG by
   shape and mean pixel difference (``PIXEL_TOL``), MP4 by its streams (codec, size, rates,
   frame and sample counts) and mean pixel difference, text (Markdown, OBJ, YAML, HTML) token
   by token with the numbers in it within a tolerance for their printed precision; manifests
   and ``MANIFEST.sha256`` by their names, with the new digests checked against the new files.

The jobs run two at a time (``PARALLEL``) in a module fixture that starts the runs of the
selected tests only, so ``-k crossmap`` runs one job.
"""

import base64
import json
import math
import os
import re
import shutil
import stat
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from pipeline_fixture import job_counts, pipeline_run, run_pipeline  # noqa: F401

#: Every kind of rule of the workflow, in the order of the pipeline.
RULES = ("demo_corpus", "extract_frames", "align_phonemes", "keyshapes", "fit_weights", "sculpt", "sculpt_request",
         "crossmap", "crossmap_table", "train_model", "phoneme_plot", "evaluate", "sources", "align_utterances",
         "animate", "preview", "report")
#: Jobs run at once (2 cores; most rules run one thread, a few use both).
PARALLEL = 2

#: (rtol, atol) of float64 numbers: a rerun of the same code on the same inputs agrees to
#: rounding (BLAS/thread order); 1e-6 catches any real change of a result.
FLOAT_TOL = (1e-6, 1e-9)
#: (rtol, atol) of float32 arrays (landmarks, USD points): float32 rounding of the same sums.
FLOAT32_TOL = (1e-5, 1e-6)
#: (rtol, atol) of numbers read from TSV/CSV (printed with 7-9 significant digits).
TABLE_TOL = (2e-6, 1e-7)
#: Interval times of TextGrids, seconds (they are printed to the microsecond or better).
TIME_TOL = 1e-3
#: WAV samples (full scale 1).
AUDIO_TOL = 1e-4
#: Mean absolute pixel difference, 0-255 levels, of images and decoded video frames.
PIXEL_TOL = 1.0
#: (rtol, atol) of numbers in text files, by suffix (Markdown and HTML print 4 significant
#: digits: one unit in the last is < 2e-3 relative); others FLOAT_TOL-like, for 6+ decimals.
TEXT_TOL = {".md": (2e-3, 1e-9), ".html": (2e-3, 1e-9), ".obj": (1e-5, 2e-6)}
TEXT_TOL_DEFAULT = (1e-5, 1e-6)
#: JSON keys that hold timings or memory of the run, not results.
VOLATILE_KEY = re.compile(r"(^|_)(s|seconds)$|per_s$|rss")
#: Modification time given to every staged file (an hour before the test: the outputs are newer).
STAGED_MTIME = time.time() - 3600
#: Files a rule reads that its inputs do not name (a params folder): copied if present.
HIDDEN_INPUTS = {"report": ["results/bench"]}

TIMESTAMP = ".snakemake_timestamp"
_NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


# ------------------------------------------------------------------ the fixture's jobs


@dataclass(frozen=True)
class Job:
    rule: str
    outputs: tuple   # paths relative to the work folder
    inputs: tuple    # as Snakemake recorded them (relative, or absolute)
    logs: tuple


def rule_kind(name):
    """The kind of a rule: its name, or the longest kind it starts with plus ``_``."""
    matches = [kind for kind in RULES if name == kind or name.startswith(kind + "_")]
    return max(matches, key=len) if matches else name


def fixture_jobs(run):
    """Every job of the fixture run, from the records Snakemake keeps per output file."""
    folder = run.work / ".snakemake" / "metadata"
    grouped = {}
    for entry in sorted(p for p in folder.rglob("*") if p.is_file()):
        record = json.loads(entry.read_text())
        if record.get("incomplete"):
            continue
        # the file name is the output path, urlsafe base64; a long one is cut into "@"-folders
        b64 = "".join(part.lstrip("@") for part in entry.relative_to(folder).parts)
        output = base64.urlsafe_b64decode(b64 + "=" * (-len(b64) % 4)).decode()
        key = (record["rule"], record["job_hash"])
        job = grouped.setdefault(key, {"outputs": [], "inputs": record["input"], "logs": record.get("log") or []})
        job["outputs"].append(output)
    return [Job(rule, tuple(sorted(j["outputs"])), tuple(j["inputs"]), tuple(j["logs"]))
            for (rule, _), j in sorted(grouped.items())]


def job_of_kind(jobs, kind):
    """The job of a kind with the fewest outputs (the quickest to run alone)."""
    mine = [job for job in jobs if rule_kind(job.rule) == kind]
    return min(mine, key=lambda job: (len(job.outputs), job.rule, job.outputs)) if mine else None


# ------------------------------------------------------------------ running one job alone


@dataclass
class RuleRun:
    job: Job
    work: Path
    cache: Path
    stdout: str
    copied: list     # input files copied, relative to the work folder
    external: list   # inputs left in place (outside the fixture's work folder)


def _in_fixture(run, path):
    """(absolute path in the fixture, path relative to its work folder or None if outside)."""
    path = Path(path)
    absolute = path if path.is_absolute() else run.work / path
    rel = Path(os.path.relpath(absolute, run.work))
    return absolute, (None if rel.parts[0] == ".." else rel)


def _is_manifest(path):
    if path.suffix != ".tsv" or not path.is_file():
        return False
    with open(path, encoding="utf-8") as f:
        header = f.readline().rstrip("\n").split("\t")
    return header[0] == "id" and any(c.endswith("_sha256") for c in header)


def _copy_readonly(source, dest):
    dest.parent.mkdir(parents=True, exist_ok=True)
    if source.is_dir():
        shutil.copytree(source, dest, dirs_exist_ok=True)  # follows the cache's symlinks
        files = [p for p in dest.rglob("*") if p.is_file()]
    else:
        shutil.copyfile(source, dest)
        files = [dest]
    for f in files:
        f.chmod(stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH)  # as --generate-unit-tests: a job must not write its inputs


def stage_job(run, job, work):
    """Copy the job's inputs and the files the Snakefile parses into ``work``."""
    from lipsync.batches import read_manifest

    work.mkdir(parents=True)
    config = work / "config.yaml"
    config.write_text(run.config.read_text().replace(str(run.work), str(work)))
    for path in (run.utterance_sheet, run.character_yaml):
        dest = work / path.relative_to(run.work)
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_text(path.read_text().replace(str(run.work), str(work)))
    copied, external = [], []
    todo = list(job.inputs) + [p for p in HIDDEN_INPUTS.get(rule_kind(job.rule), []) if (run.work / p).exists()]
    seen = set()
    while todo:
        source, rel = _in_fixture(run, todo.pop(0))
        if source in seen:
            continue
        seen.add(source)
        if rel is None:
            assert source.exists(), source
            external.append(str(source))
            continue
        dest = work / rel
        if not dest.exists():
            _copy_readonly(source, dest)
        copied.append(str(rel))
        if _is_manifest(source):  # a batch job reads the files its input manifest lists
            for entry in read_manifest(source, check=False).values():
                todo += list(entry.values())
    # one modification time for everything staged: Snakemake adds the producer of an input
    # named as rules.<name>.output whatever --allowed-rules says, and would run it if one
    # of its inputs looked newer than its outputs (copy order)
    for path in [work, *work.rglob("*")]:
        os.utime(path, (STAGED_MTIME, STAGED_MTIME), follow_symlinks=False)
    return config, copied, external


def run_job_alone(run, job, root):
    """Stage the job in ``root/work`` and run it with an empty cache; the run's output."""
    work, cache = root / "work", root / "cache"
    cache.mkdir(parents=True)
    config, copied, external = stage_job(run, job, work)
    proc = run_pipeline(run.src, work, *job.outputs, "--allowed-rules", job.rule, config_file=config,
                        cache_dir=cache, timeout=900)
    return RuleRun(job=job, work=work, cache=cache, stdout=proc.stdout, copied=copied, external=external)


@pytest.fixture(scope="module")
def jobs(pipeline_run):
    return fixture_jobs(pipeline_run)


@pytest.fixture(scope="module")
def rule_runs(request, pipeline_run, jobs, tmp_path_factory):
    """kind -> future RuleRun, started for the selected tests of this module, PARALLEL at a time."""
    kinds = [item.callspec.params["kind"] for item in request.session.items
             if item.module is request.module and "kind" in getattr(getattr(item, "callspec", None), "params", {})]
    pool = ThreadPoolExecutor(max_workers=PARALLEL)
    futures = {}
    for kind in dict.fromkeys(kinds):
        job = job_of_kind(jobs, kind)
        if job is not None:
            futures[kind] = pool.submit(run_job_alone, pipeline_run, job, tmp_path_factory.mktemp(f"rule_{kind}"))
    yield futures
    pool.shutdown(wait=True, cancel_futures=True)


# ------------------------------------------------------------------ comparing outputs


def _normalise(text, work):
    return text.replace(str(work), "<work>")


def _assert_arrays(actual, expected, what, tol=None):
    actual, expected = np.asarray(actual), np.asarray(expected)
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape} != {expected.shape}"
    assert actual.dtype.kind == expected.dtype.kind, f"{what}: dtype {actual.dtype} != {expected.dtype}"
    if expected.dtype.kind == "f" or expected.dtype.kind == "c":
        rtol, atol = tol or (FLOAT32_TOL if expected.dtype.itemsize <= 4 else FLOAT_TOL)
        assert_allclose(actual, expected, rtol=rtol, atol=atol, equal_nan=True, err_msg=what)
    else:
        assert np.array_equal(actual, expected), f"{what}: values differ"


def compare_npz(new, old, ctx):
    with np.load(new, allow_pickle=False) as a, np.load(old, allow_pickle=False) as b:
        assert sorted(a.files) == sorted(b.files), new
        for key in b.files:
            x, y = a[key], b[key]
            if x.dtype.kind == "U" and y.ndim == 0 and _json_doc(str(y)) is not None:
                # a JSON document kept as a string (e.g. the key-shapes' params and AP report)
                _compare_json_values(_json_doc(ctx.norm_new(str(x))), _json_doc(ctx.norm_old(str(y))),
                                     f"{new}[{key}]")
                continue
            if x.dtype.kind == "U":
                x, y = np.vectorize(ctx.norm_new)(x) if x.size else x, np.vectorize(ctx.norm_old)(y) if y.size else y
            _assert_arrays(x, y, f"{new}[{key}]")


def _json_doc(text):
    """The JSON object or list a string holds, or None."""
    if not text.lstrip().startswith(("{", "[")):
        return None
    try:
        return json.loads(text)
    except ValueError:
        return None


def compare_table(new, old, ctx):
    import pandas as pd

    sep = "," if new.suffix == ".csv" else "\t"
    a = pd.read_csv(new, sep=sep, keep_default_na=False)
    b = pd.read_csv(old, sep=sep, keep_default_na=False)
    assert list(a.columns) == list(b.columns), new
    assert len(a) == len(b), f"{new}: {len(a)} rows, expected {len(b)}"
    digests = [c for c in b.columns if str(c).endswith("_sha256")]
    for column in b.columns:
        if column in digests:
            continue  # digests of files compared by value below
        x, y = a[column], b[column]
        if pd.api.types.is_numeric_dtype(y) and pd.api.types.is_numeric_dtype(x):
            rtol, atol = TABLE_TOL
            assert_allclose(x.to_numpy(float), y.to_numpy(float), rtol=rtol, atol=atol, err_msg=f"{new}:{column}")
        else:
            assert [ctx.norm_new(str(v)) for v in x] == [ctx.norm_old(str(v)) for v in y], f"{new}:{column}"
    if digests:  # a batch manifest: the new digests are those of the new files
        from lipsync.batches import read_manifest

        read_manifest(new, check=True)


def _compare_json_values(a, b, where):
    if isinstance(b, dict):
        assert isinstance(a, dict), where
        keys = [k for k in b if not VOLATILE_KEY.search(str(k))]
        assert sorted(k for k in a if not VOLATILE_KEY.search(str(k))) == sorted(keys), where
        for k in keys:
            _compare_json_values(a[k], b[k], f"{where}.{k}")
    elif isinstance(b, list):
        assert isinstance(a, list) and len(a) == len(b), f"{where}: {a!r:.200} != {b!r:.200}"
        for i, (x, y) in enumerate(zip(a, b)):
            _compare_json_values(x, y, f"{where}[{i}]")
    elif isinstance(b, bool) or b is None or isinstance(b, str):
        assert a == b, f"{where}: {a!r} != {b!r}"
    elif isinstance(b, (int, float)):
        assert isinstance(a, (int, float)) and not isinstance(a, bool), f"{where}: {a!r} != {b!r}"
        rtol, atol = FLOAT_TOL
        assert (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=rtol, abs_tol=atol), \
            f"{where}: {a!r} != {b!r}"
    else:
        assert a == b, where


def compare_json(new, old, ctx):
    a = json.loads(ctx.norm_new(new.read_text()))
    b = json.loads(ctx.norm_old(old.read_text()))
    _compare_json_values(a, b, str(new))


def _tokens(text):
    numbers = [float(m) for m in _NUMBER.findall(text)]
    return _NUMBER.sub("#", text), numbers


def _compare_text_numbers(a, b, where, tol):
    words_a, numbers_a = _tokens(a)
    words_b, numbers_b = _tokens(b)
    if words_a != words_b:
        lines = [(x, y) for x, y in zip(words_a.splitlines(), words_b.splitlines()) if x != y]
        raise AssertionError(f"{where}: text differs, first: {lines[:1]!r:.400}")
    rtol, atol = tol
    assert_allclose(numbers_a, numbers_b, rtol=rtol, atol=atol, err_msg=where)


def compare_text(new, old, ctx):
    _compare_text_numbers(ctx.norm_new(new.read_text()), ctx.norm_old(old.read_text()), str(new),
                          TEXT_TOL.get(new.suffix, TEXT_TOL_DEFAULT))


def compare_digest_list(new, old, ctx):
    """``MANIFEST.sha256`` (``digest  name`` lines): same names, digests of the new files."""
    import hashlib

    def listed(path):
        return {line.split(maxsplit=1)[1].strip().lstrip("*"): line.split()[0]
                for line in path.read_text().splitlines() if line.strip()}

    a, b = listed(new), listed(old)
    assert sorted(a) == sorted(b), new
    for name, digest in a.items():
        assert hashlib.sha256((new.parent / name).read_bytes()).hexdigest() == digest, f"{new}: {name}"


def compare_textgrid(new, old, ctx):
    from praatio import textgrid

    from lipsync.alignment import read_textgrid

    names = [list(textgrid.openTextgrid(str(p), includeEmptyIntervals=False).tierNames) for p in (new, old)]
    assert names[0] == names[1], new
    a, b = read_textgrid(new), read_textgrid(old)
    assert abs(a.duration - b.duration) <= TIME_TOL, new
    for tier in ("words", "phones"):
        x, y = getattr(a, tier), getattr(b, tier)
        assert [label for _, _, label in x] == [label for _, _, label in y], f"{new}: {tier}"
        if y:
            assert_allclose(np.array([(s, e) for s, e, _ in x]), np.array([(s, e) for s, e, _ in y]), rtol=0,
                            atol=TIME_TOL, err_msg=f"{new}: {tier}")


def compare_wav(new, old, ctx):
    import soundfile as sf

    a, rate_a = sf.read(str(new), always_2d=True)
    b, rate_b = sf.read(str(old), always_2d=True)
    assert rate_a == rate_b and a.shape == b.shape, (new, rate_a, rate_b, a.shape, b.shape)
    assert_allclose(a, b, rtol=0, atol=AUDIO_TOL, err_msg=str(new))


def _decode_image(data_or_path):
    import cv2

    if isinstance(data_or_path, bytes):
        return cv2.imdecode(np.frombuffer(data_or_path, np.uint8), cv2.IMREAD_UNCHANGED)
    return cv2.imread(str(data_or_path), cv2.IMREAD_UNCHANGED)


def _assert_images(a, b, where):
    assert a is not None and b is not None, f"{where}: does not decode"
    assert a.shape == b.shape and a.dtype == b.dtype, f"{where}: {a.shape} != {b.shape}"
    diff = np.abs(a.astype(float) - b.astype(float)).mean()
    assert diff <= PIXEL_TOL, f"{where}: mean pixel difference {diff:.2f} > {PIXEL_TOL}"


def compare_image(new, old, ctx):
    _assert_images(_decode_image(new), _decode_image(old), str(new))


def _video_summary(path):
    import av

    with av.open(str(path)) as container:
        summary = {
            "video": [(s.codec_context.name, s.codec_context.width, s.codec_context.height, s.average_rate)
                      for s in container.streams.video],
            "audio": [(s.codec_context.name, s.rate, s.channels) for s in container.streams.audio],
        }
        frames = [f.to_ndarray(format="gray").astype(np.float32) for f in container.decode(video=0)] \
            if container.streams.video else []
    samples = 0
    if summary["audio"]:
        with av.open(str(path)) as container:
            samples = sum(f.samples for f in container.decode(audio=0))
    return summary, frames, samples


def compare_video(new, old, ctx):
    (sa, fa, na), (sb, fb, nb) = _video_summary(new), _video_summary(old)
    assert sa == sb, f"{new}: streams {sa} != {sb}"
    assert len(fa) == len(fb), f"{new}: {len(fa)} video frames, expected {len(fb)}"
    assert na == nb, f"{new}: {na} audio samples, expected {nb}"
    if fb:
        diff = np.mean([np.abs(x - y).mean() for x, y in zip(fa, fb)])
        assert diff <= PIXEL_TOL, f"{new}: mean pixel difference {diff:.2f} > {PIXEL_TOL}"


def compare_usd(new, old, ctx):
    from lipsync.usd_export import check_usd, read_metadata, read_points

    assert check_usd(new) == [], new
    a, b = read_points(new), read_points(old)
    rtol, atol = FLOAT32_TOL
    assert a.shape == b.shape, new
    assert_allclose(a, b, rtol=rtol, atol=atol * max(1.0, float(np.abs(b).max())), err_msg=str(new))
    meta_a, meta_b = read_metadata(new), read_metadata(old)
    _compare_json_values(json.loads(json.dumps(meta_a, default=str)), json.loads(json.dumps(meta_b, default=str)),
                         f"{new} metadata")
    if meta_b["audio"]:  # the audio the USD names, next to it
        compare_file(new.parent / meta_a["audio"], old.parent / meta_b["audio"], ctx)


def compare_glb(new, old, ctx):
    from lipsync.gltf_export import read_glb

    a, b = read_glb(new), read_glb(old)
    rtol, atol = FLOAT32_TOL
    for key in ("rest", "offsets", "weights", "times"):
        assert a[key].shape == b[key].shape, f"{new} {key}"
        assert_allclose(a[key], b[key], rtol=rtol, atol=atol * max(1.0, float(np.abs(b[key]).max())),
                        err_msg=f"{new} {key}")
    assert_array_equal(a["faces"], b["faces"])
    assert a["names"] == b["names"] and a["extensions"] == b["extensions"], new
    _compare_json_values(a["extras"], b["extras"], f"{new} extras")
    if b["extras"].get("audio"):  # the audio the file names, next to it
        compare_file(new.parent / a["extras"]["audio"], old.parent / b["extras"]["audio"], ctx)


def compare_script(new, old, ctx):
    """A .glb's script twin holds that .glb's bytes; the player's bundle is copied unchanged."""
    if new.name.endswith(".glb.js"):
        text = new.read_text()
        assert base64.b64decode(text.split('"')[1]) == new.with_suffix("").read_bytes(), new
        compare_glb(new.with_suffix(""), old.with_suffix(""), ctx)
    else:
        assert new.read_bytes() == old.read_bytes(), new


_DATA_URI = re.compile(r"data:image/png;base64,([A-Za-z0-9+/=]+)")


def compare_html(new, old, ctx):
    a, b = ctx.norm_new(new.read_text()), ctx.norm_old(old.read_text())
    images_a, images_b = _DATA_URI.findall(a), _DATA_URI.findall(b)
    assert len(images_a) == len(images_b), f"{new}: {len(images_a)} images, expected {len(images_b)}"
    for k, (x, y) in enumerate(zip(images_a, images_b)):
        _assert_images(_decode_image(base64.b64decode(x)), _decode_image(base64.b64decode(y)), f"{new} image {k}")
    _compare_text_numbers(_DATA_URI.sub("data:image/png", a), _DATA_URI.sub("data:image/png", b), str(new),
                          TEXT_TOL[".html"])


COMPARE = {
    ".npz": compare_npz, ".tsv": compare_table, ".csv": compare_table, ".json": compare_json,
    ".TextGrid": compare_textgrid, ".wav": compare_wav, ".png": compare_image, ".mp4": compare_video,
    ".usdc": compare_usd, ".usda": compare_usd, ".usd": compare_usd, ".html": compare_html,
    ".sha256": compare_digest_list, ".md": compare_text, ".obj": compare_text, ".yaml": compare_text,
    ".txt": compare_text, ".glb": compare_glb, ".js": compare_script,
}


@dataclass
class Context:
    new_work: Path
    old_work: Path

    def norm_new(self, text):
        return _normalise(text, self.new_work)

    def norm_old(self, text):
        return _normalise(text, self.old_work)


def compare_file(new, old, ctx):
    """Compare one output (file or folder) of the new run with the fixture's; its kind by suffix."""
    new, old = Path(new), Path(old)
    assert new.exists(), f"{new} was not written"
    if old.is_dir():  # Snakemake marks a directory output with a .snakemake_timestamp file
        listing = sorted(str(p.relative_to(old)) for p in old.rglob("*") if p.is_file() and p.name != TIMESTAMP)
        assert sorted(str(p.relative_to(new)) for p in new.rglob("*") if p.is_file() and p.name != TIMESTAMP) \
            == listing, new
        for rel in listing:
            compare_file(new / rel, old / rel, ctx)
        return
    compare = COMPARE.get(new.suffix)
    assert compare is not None, f"no comparison for {new.suffix} files ({new}): add one to COMPARE"
    compare(new, old, ctx)


# ------------------------------------------------------------------ the tests


def _job_block(output, rule):
    """The fields (``input``, ``output``, ...) of the job block Snakemake printed for ``rule``."""
    lines = output.splitlines()
    start = next((i for i, line in enumerate(lines) if re.match(rf"^(local)?rule {re.escape(rule)}:\s*$", line)),
                 None)
    assert start is not None, f"no job of {rule} in the output:\n{output[-3000:]}"
    fields = {}
    for line in lines[start + 1:]:
        match = re.match(r"^    (\w+): (.*)$", line)
        if not match:
            break
        fields[match.group(1)] = [v.strip() for v in match.group(2).split(", ")]
    return fields


def test_every_rule_of_the_run_has_a_rule_test(jobs):
    kinds = {rule_kind(job.rule) for job in jobs}
    assert kinds == set(RULES), f"rules without a test: {kinds - set(RULES)}; tested, not run: {set(RULES) - kinds}"


def test_jobs_come_from_snakemakes_records(pipeline_run, jobs):
    # every recorded job ran in the fixture run (its log shows the job) and left its outputs
    ran = set(re.findall(r"^\s*(?:local)?rule (\w+):\s*$", pipeline_run.stdout, re.M))
    for job in jobs:
        assert job.rule in ran, job.rule
        for out in job.outputs:
            assert (pipeline_run.work / out).exists(), out
    # the records of one job's outputs are grouped into one job
    assert job_of_kind(jobs, "report").outputs == ("results/report.html", "results/report_files/player.js")
    assert len(job_of_kind(jobs, "keyshapes").outputs) == 3


@pytest.mark.parametrize("kind", RULES)
def test_rule_alone(kind, pipeline_run, jobs, rule_runs):
    job = job_of_kind(jobs, kind)
    assert job is not None, f"no job of rule {kind} in the fixture run"
    result = rule_runs[kind].result()
    out = result.stdout
    print(f"\n{job.rule}: {len(result.copied)} input files copied, {len(result.external)} left in place "
          f"({', '.join(result.external) or '-'}); outputs: {len(job.outputs)}")

    # the rule ran, alone: one job of it, nothing upstream, nothing fetched from the cache
    assert job_counts(out, skip=(), by_kind=False) == {job.rule: 1}, out[-3000:]
    # the job Snakemake built from the copied files is the recorded one: same inputs, outputs
    printed = _job_block(out, job.rule)
    ctx = Context(new_work=result.work, old_work=pipeline_run.work)
    assert sorted(map(ctx.norm_new, printed.get("input", []))) == sorted(map(ctx.norm_old, job.inputs)), printed
    assert sorted(printed["output"]) == sorted(job.outputs), printed
    moved = set(re.findall(r"Moving output file (\S+) to cache\.", out))
    linked = set(re.findall(r"Symlinking output file (\S+) from cache\.", out))
    assert linked <= moved, f"fetched from the cache: {sorted(linked - moved)}"
    cached_in_fixture = {f for f in job.outputs if f"Moving output file {f} to cache." in pipeline_run.stdout}
    if cached_in_fixture:  # a cached rule: every output computed now and stored in the test's own cache
        assert moved == set(job.outputs), (sorted(moved), job.outputs)
    for output in job.outputs:  # written now, not staged
        assert (result.work / output).stat().st_mtime > STAGED_MTIME + 1, output
    for log in job.logs:  # a script that logged in the fixture run logs again
        if (pipeline_run.work / log).stat().st_size > 0:
            assert (result.work / log).stat().st_size > 0, f"{log} is empty: the job's script did not run"

    for output in job.outputs:
        compare_file(result.work / output, pipeline_run.work / output, ctx)
