"""The between-workflow cache with checksums (workflow/rules/cache.smk, lipsync.cache_entries)
and the recovery after a crash (workflow/rules/recovery.smk), on a workflow of two small rules.

Each test runs the real Snakemake on a Snakefile in the test's folder that includes the
project's two rule files, with an output cache of its own.
"""

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from lipsync.cache_entries import checksum_path, read_checksums
from workflow_helpers import REPO, SNAKEMAKE

SNAKEFILE = f"""
config.setdefault("results", "results")
include: "{REPO}/workflow/rules/cache.smk"
include: "{REPO}/workflow/rules/recovery.smk"

rule data:
    output: multiext("results/data", table=".tsv", blob=".bin")
    cache: True
    params: rows=5
    shell: "seq {{params.rows}} > {{output.table}} && head -c 100000 /dev/urandom > {{output.blob}}"

rule count:
    input: "results/data.tsv"
    output: "results/count.txt"
    shell: "wc -l < {{input}} > {{output}}"
"""


def _snakemake(work, *args, check=True):
    env = dict(os.environ, SNAKEMAKE_OUTPUT_CACHE=str(work / "cache"))
    cmd = [str(SNAKEMAKE), "--snakefile", str(work / "Snakefile"), "--directory", str(work), "--cores", "1",
           "--cache", "--rerun-incomplete", *args, "results/count.txt"]
    proc = subprocess.run(cmd, cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          timeout=300)
    if check and proc.returncode != 0:
        raise AssertionError(f"snakemake failed ({proc.returncode}):\n{proc.stdout[-4000:]}")
    return proc.stdout


@pytest.fixture
def cached(tmp_path):
    """A finished run of the small workflow: (work folder, {output: its cache file})."""
    (tmp_path / "Snakefile").write_text(SNAKEFILE)
    (tmp_path / "cache").mkdir()
    out = _snakemake(tmp_path)
    assert "Stored output file results/data.bin in cache" in out
    (sums,) = (tmp_path / "cache" / "checksums").iterdir()
    key = sums.name.removesuffix(".sha256")
    entries = {f"results/data{ext}": tmp_path / "cache" / f"{key}{ext}" for ext in (".tsv", ".bin")}
    return tmp_path, key, entries


def _restore(work):
    """Delete results/ and run again: the cached rule's outputs come from the cache."""
    import shutil

    shutil.rmtree(work / "results")
    return _snakemake(work)


def test_entries_are_read_only_files_with_their_checksums(cached):
    work, key, entries = cached
    recorded = read_checksums(checksum_path(work / "cache", key))
    for output, entry in entries.items():
        assert entry.stat().st_mode & 0o777 == 0o444
        assert recorded[entry.name] == hashlib.sha256(entry.read_bytes()).hexdigest()
        assert (work / output).read_bytes() == entry.read_bytes()


def test_restored_outputs_are_copies_that_do_not_write_through(cached):
    work, _, entries = cached
    before = entries["results/data.tsv"].read_bytes()
    out = _restore(work)
    assert "Restored output file results/data.tsv from cache" in out
    restored = work / "results" / "data.tsv"
    assert not restored.is_symlink() and restored.read_bytes() == before
    restored.write_text("edited in results/\n")  # as a user or a DCC tool would
    assert entries["results/data.tsv"].read_bytes() == before
    assert restored.stat().st_ino != entries["results/data.tsv"].stat().st_ino


def _truncate(path):
    data = path.read_bytes()
    path.chmod(0o644)
    path.write_bytes(data[: len(data) // 2])


def _flip_bit(path):
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0x10
    path.chmod(0o644)
    path.write_bytes(bytes(data))


def _replace(path):
    path.chmod(0o644)
    tmp = path.with_name("replacement")
    tmp.write_bytes(os.urandom(path.stat().st_size))  # same size, other bytes, a new file
    os.replace(tmp, path)


@pytest.mark.parametrize(("damage", "output"), [(_truncate, "results/data.bin"), (_flip_bit, "results/data.tsv"),
                                                (_replace, "results/data.bin")],
                         ids=["truncated", "bit-flipped", "replaced"])
def test_a_damaged_entry_is_reported_discarded_and_rebuilt_in_one_run(cached, damage, output):
    work, key, entries = cached
    good = {out: entry.read_bytes() for out, entry in entries.items()}
    damage(entries[output])
    out = _restore(work)
    # reported, naming the output and the cache file, and the job ran again
    assert f"corrupt cache entry {entries[output]} (for {output})" in out, out[-3000:]
    assert "Stored output file results/data.bin in cache" in out
    # never a broken file in results/: the table is the job's, the blob (random) new and valid
    assert (work / "results/data.tsv").read_bytes() == good["results/data.tsv"]
    assert (work / "results/count.txt").read_text().strip() == "5"
    recorded = read_checksums(checksum_path(work / "cache", key))
    for out_name, entry in entries.items():
        assert (work / out_name).read_bytes() == entry.read_bytes()
        assert recorded[entry.name] == hashlib.sha256(entry.read_bytes()).hexdigest()
    # repaired: the next restore takes the new entry without complaint
    again = _restore(work)
    assert "corrupt" not in again and "Restored output file results/data.bin from cache" in again


def test_an_entry_without_checksums_is_computed_again(cached):
    work, key, entries = cached
    checksum_path(work / "cache", key).unlink()  # e.g. stored by Snakemake's own cache
    out = _restore(work)
    assert "Restored output file" not in out and "Stored output file results/data.tsv in cache" in out
    assert checksum_path(work / "cache", key).is_file()


# ------------------------------------------------------------------ after a crash


def _dead_pid():
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], stdout=subprocess.PIPE, text=True)
    return int(proc.stdout)


def _crash_leftovers(work, pid):
    """What a run killed with SIGKILL leaves: its lock, its run record, temporary files."""
    from lipsync.atomic import host_name

    locks = work / ".snakemake" / "locks"
    locks.mkdir(parents=True, exist_ok=True)
    (locks / "0.output.lock").write_text("results/count.txt\n")
    runs = work / ".snakemake" / "lipsync" / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    (runs / f"{host_name()}~{pid}").touch()
    debris = [work / "results" / f".count.txt.~{host_name()}~{pid}~abc123.txt",
              work / "cache" / f".deadbeef.bin.~{host_name()}~{pid}~xyz789.bin"]
    for path in debris:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"partial")
    return debris


def test_the_same_command_runs_again_after_a_crash(cached):
    work, _, _ = cached
    (work / "results" / "count.txt").unlink()
    debris = _crash_leftovers(work, _dead_pid())
    out = _snakemake(work)
    assert "removed the lock of a Snakemake run that was killed" in out
    assert (work / "results" / "count.txt").read_text().strip() == "5"
    assert not any(p.exists() for p in debris)
    assert list((work / ".snakemake" / "lipsync" / "runs").iterdir()) == []


def test_the_lock_of_a_live_run_is_kept(cached):
    work, _, _ = cached
    (work / "results" / "count.txt").unlink()
    _crash_leftovers(work, _dead_pid())
    from lipsync.atomic import host_name

    live = work / ".snakemake" / "lipsync" / "runs" / f"{host_name()}~{os.getpid()}"  # this test: alive
    live.touch()
    out = _snakemake(work, check=False)
    assert "Directory cannot be locked" in out
    assert (work / ".snakemake" / "locks" / "0.output.lock").is_file()
    live.unlink()
