"""Fault injection: kill the workflow at many points, rerun, and compare with a clean run.

``python -m lipsync.faults [--sentences 4] [--preview-size 512] [--max-kills N] [--work DIR] [--json PATH]``

1. A reference run: the demo at reduced size (``demo: {sentences: N}``, N >= 3 so that the
   evaluation has clips to train and test on; previews of ``--preview-size`` pixels), uninterrupted,
   in a folder and output cache of its own, with the command the README gives
   (``snakemake`` with the default profile). Its job starts and durations are timed.
2. A faulty run, in other folders, from empty: started, then its whole process group is
   killed with SIGKILL at a kill point, then started again with the *same* command (the
   README's advice after a crash), and so on through every kill point; then run to the
   end. Kill points, in the order of the run: a few seconds after a start (parsing the
   workflow, building the DAG), the start of every job and part-way through it (by its
   reference duration), the moment the cache starts storing a job's outputs, and, after
   ``results/`` is deleted, while the cache restores them. A kill point whose job has
   already finished is skipped (the chain goes on with the next).
3. The SHA-256 of every file under the two ``results/`` folders are compared (``logs/``
   and ``benchmarks/`` left out: they hold times), and the faulty run's ``results/`` and
   cache are searched for leftovers: temporary files (:mod:`lipsync.atomic` names, any
   other hidden file), files in the cache that are no complete entry, entries whose
   checksums do not match.

The summary (kill points, differing outputs, leftovers, times) is printed as JSON and
written to ``--json``; the exit status is 1 if anything differs or is left over.
"""

import argparse
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: Folders of results/ that hold run times (logs, Snakemake benchmark files), not results.
TIMED = ("logs", "benchmarks")
_JOB_START = re.compile(r"^(?:local)?rule (\S+):$")
_JOB_DONE = re.compile(r"^Finished jobid: \d+ \(Rule: (\S+)\)")
_STORING = re.compile(r"^Storing the outputs of rule (\S+) in cache")
_RESTORING = re.compile(r"^Restoring the outputs of rule (\S+) from cache")
_ENTRY = re.compile(r"^[0-9a-f]{64}")
_CHECKSUMS = re.compile(r"^[0-9a-f]{64}\.sha256$")
#: Cached jobs with the largest outputs: killed as the cache starts storing them, and (after
#: results/ is deleted) as it starts restoring them.
STORE_KILLS = ("demo_corpus", "keyshapes", "crossmap")


class Run:
    """One ``snakemake`` process in its own process group, its output lines timed."""

    def __init__(self, work, cache, config, cores):
        cmd = [
            str(Path(sys.executable).with_name("snakemake")), "--snakefile", str(REPO / "Snakefile"),
            "--directory", str(work), "--profile", str(REPO / "profiles" / "default"),
            "--cores", str(cores), "--configfile", str(config),
        ]
        env = dict(os.environ, SNAKEMAKE_OUTPUT_CACHE=str(cache))
        self.start = time.monotonic()
        self.lines = []  # (seconds since start, line)
        self.proc = subprocess.Popen(cmd, cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, start_new_session=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append((time.monotonic() - self.start, line.rstrip("\n")))

    def first(self, pattern, group=None):
        """Seconds at which a line first matched ``pattern`` (its group 1 equal to ``group``)."""
        for t, line in list(self.lines):
            match = pattern.match(line)
            if match and (group is None or match.group(1) == group):
                return t
        return None

    def matches(self, pattern):
        return [m.group(1) for _, line in list(self.lines) if (m := pattern.match(line))]

    def kill(self):
        """SIGKILL the whole process group (Snakemake, its jobs and their workers)."""
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.wait()
        while True:  # members that were still starting up
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                break
            time.sleep(0.05)

    def wait(self):
        code = self.proc.wait()
        self._reader.join()
        return code

    @property
    def output(self):
        return "\n".join(line for _, line in self.lines)


def _write_config(path, sentences, preview_size):
    # the performer alone: the ICT head of the default run goes through the same rules and
    # would only lengthen every killed run
    path.write_text(f"demo: {{sentences: {int(sentences)}}}\n"
                    f"preview: {{width: {int(preview_size)}, height: {int(preview_size)}}}\n"
                    "characters: [performer]\n")


def reference_run(root, sentences, cores, preview_size=512):
    """The uninterrupted run: its folder and, per job, (start s, duration s) in start order."""
    work, cache = root / "reference", root / "reference-cache"
    work.mkdir(parents=True)
    cache.mkdir()
    config = root / "config.yaml"
    _write_config(config, sentences, preview_size)
    run = Run(work, cache, config, cores)
    if run.wait() != 0:
        raise RuntimeError(f"the reference run failed:\n{run.output[-4000:]}")
    jobs = {}
    for rule in run.matches(_JOB_START):
        start, done = run.first(_JOB_START, rule), run.first(_JOB_DONE, rule)
        jobs[rule] = (start, (done or start) - start)
    return work, jobs, time.monotonic() - run.start


def kill_points(jobs, early=(2.0, 6.0), max_kills=None):
    """The kill points of the faulty run, in the order they come in the reference run.

    Returns
    -------
    list of dict
        ``{"after": "start" | "job" | "storing", "rule": ..., "delay": s}``: ``delay``
        seconds after the run started, a job started, or the cache began storing a job's
        outputs.
    """
    points = [(t, {"after": "start", "rule": None, "delay": t}) for t in early]
    for rule, (start, duration) in jobs.items():
        if rule == "all":
            continue
        points.append((start + 0.2, {"after": "job", "rule": rule, "delay": 0.2}))
        if duration > 3.0:  # and part-way through (soon enough to come before its end on a faster run)
            delay = round(min(duration / 2, 2.0), 1)
            points.append((start + delay, {"after": "job", "rule": rule, "delay": delay}))
        if rule in STORE_KILLS:
            points.append((start + duration, {"after": "storing", "rule": rule, "delay": 0.0}))
    points = [point for _, point in sorted(points, key=lambda item: item[0])]
    if max_kills is not None and len(points) > max_kills:  # spread evenly over the run
        points = [points[round(i * (len(points) - 1) / (max_kills - 1))] for i in range(max_kills)]
    return points


def _trigger_time(run, point):
    if point["after"] == "start":
        return point["delay"]
    pattern = {"job": _JOB_START, "storing": _STORING, "restoring": _RESTORING}[point["after"]]
    t = run.first(pattern, point["rule"])
    return None if t is None else t + point["delay"]


def run_until(work, cache, config, cores, point, timeout=3600):
    """Start the workflow, kill it at ``point`` (or let it end); what happened."""
    run = Run(work, cache, config, cores)
    deadline = time.monotonic() + timeout
    while run.proc.poll() is None and time.monotonic() < deadline:
        t = None if point is None else _trigger_time(run, point)
        if t is not None and time.monotonic() - run.start >= t:
            run.kill()
            return {"killed": True, "at_s": round(time.monotonic() - run.start, 2), "run": run}
        time.sleep(0.05)
    if run.proc.poll() is None:
        run.kill()
        raise RuntimeError(f"the run did not end within {timeout} s")
    return {"killed": False, "code": run.wait(), "run": run}


def digests(results):
    """SHA-256 of every file under ``results`` (relative path -> hex), timed folders left out."""
    out = {}
    for path in sorted(Path(results).rglob("*")):
        rel = path.relative_to(results)
        if rel.parts[0] in TIMED or not path.is_file():
            continue
        out[rel.as_posix()] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def leftovers(results, cache):
    """Temporary files and broken cache entries left under ``results`` and ``cache``."""
    from lipsync.atomic import temporary_writer
    from lipsync.cache_entries import CHECKSUMS, read_checksums

    found = []
    for path in Path(results).rglob("*"):
        name = path.name
        if temporary_writer(name) is not None or (name.startswith(".") and name != ".snakemake_timestamp"):
            found.append(f"temporary: {path}")
    listed = set()
    checksum_dir = Path(cache) / CHECKSUMS
    for path in sorted(checksum_dir.glob("*")):
        if not _CHECKSUMS.match(path.name):
            found.append(f"not a checksum file: {path}")
            continue
        for name, digest in read_checksums(path).items():
            entry = Path(cache) / name
            listed.add(name)
            if not entry.is_file():
                found.append(f"entry file missing: {entry}")
            elif hashlib.sha256(entry.read_bytes()).hexdigest() != digest:
                found.append(f"entry file differs from its checksum: {entry}")
    for path in Path(cache).iterdir():
        if path.name == CHECKSUMS:
            continue
        if not _ENTRY.match(path.name) or not path.is_file():
            found.append(f"temporary: {path}")
        elif path.name not in listed:
            found.append(f"file of no complete entry: {path}")
    return sorted(found)


def faulty_run(root, jobs, cores, max_kills=None, restore_kills=STORE_KILLS):
    """The chain of killed runs and reruns, then the run to the end; its folder and kill log."""
    work, cache = root / "faulty", root / "faulty-cache"
    work.mkdir()
    cache.mkdir()
    config = root / "config.yaml"
    log, finished = [], set()

    def attempt(point):
        result = run_until(work, cache, config, cores, point)
        run = result.pop("run")
        finished.update(run.matches(_JOB_DONE))
        if not result["killed"] and result["code"] != 0:
            raise RuntimeError(f"a rerun after a kill failed (exit {result['code']}):\n{run.output[-5000:]}")
        log.append({**(point or {"after": "end"}), **result})
        return result

    for point in kill_points(jobs, max_kills=max_kills):
        if point["rule"] in finished:
            continue
        if not attempt(point)["killed"]:
            break
    attempt(None)
    # the cache restores what results/ lost: kill while it does
    shutil.rmtree(work / "results")
    for rule in restore_kills:
        if not attempt({"after": "restoring", "rule": rule, "delay": 0.0})["killed"]:
            break
    final = attempt(None)
    check = run_until(work, cache, config, cores, None)["run"]
    if "Nothing to be done" not in check.output:
        raise RuntimeError(f"a run after the final one still had work to do:\n{check.output[-3000:]}")
    return work, cache, log, final


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m lipsync.faults", description=__doc__.split("\n\n")[0])
    parser.add_argument("--sentences", type=int, default=4, help="demo sentences (reduced size, >= 3)")
    parser.add_argument("--preview-size", type=int, default=512, help="preview width and height, pixels")
    parser.add_argument("--max-kills", type=int, default=None, help="at most this many kill points in the run "
                        "(spread evenly; default all), plus up to 3 while restoring")
    parser.add_argument("--cores", type=int, default=2)
    parser.add_argument("--work", type=Path, default=None, help="folder for the runs (default: temporary, removed)")
    parser.add_argument("--json", type=Path, default=None, help="also write the summary here")
    args = parser.parse_args(argv)
    root = args.work or Path(tempfile.mkdtemp(prefix="lipsync-faults-"))
    root.mkdir(parents=True, exist_ok=True)
    try:
        summary = check_faults(root, args.sentences, args.cores, args.preview_size, args.max_kills)
    finally:
        if args.work is None:
            shutil.rmtree(root, ignore_errors=True)
    text = json.dumps(summary, indent=2)
    print(text)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    return 0 if summary["ok"] else 1


def check_faults(root, sentences=4, cores=2, preview_size=512, max_kills=None, restore_kills=STORE_KILLS):
    """Reference run, faulty run, comparison (module docstring); the summary as a dict."""
    if sentences < 3:
        raise ValueError(f"sentences must be >= 3 (the evaluation trains and tests on clips), got {sentences}")
    t0 = time.monotonic()
    reference, jobs, reference_s = reference_run(Path(root), sentences, cores, preview_size)
    work, cache, log, _ = faulty_run(Path(root), jobs, cores, max_kills, restore_kills)
    a, b = digests(reference / "results"), digests(work / "results")
    differing = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    left = leftovers(work / "results", cache)
    kills = [entry for entry in log if entry.get("killed")]
    return {
        "ok": not differing and not left,
        "sentences": sentences,
        "kill_points": len(kills),
        "kills": [{k: v for k, v in entry.items() if k in ("after", "rule", "delay", "at_s")} for entry in kills],
        "outputs_compared": len(a),
        "differing_outputs": differing,
        "leftovers": left,
        "reference_run_s": round(reference_s, 1),
        "total_s": round(time.monotonic() - t0, 1),
    }


if __name__ == "__main__":
    sys.exit(main())
