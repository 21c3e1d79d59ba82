"""The cluster profile on a real SLURM cluster: `make cluster-test` (needs root, a few minutes).

scripts/slurm-cluster.sh starts a one-machine cluster (munged, slurmctld, slurmd from Debian's
slurm-wlm and munge, all state in a folder of the test's); the demo at reduced size then runs
once locally (profiles/default) and once through profiles/slurm, each from an empty output
cache, and the two results/ folders must hold the same bytes. The SLURM run's log must show
every job that is not a local rule submitted with sbatch, under job ids that slurmctld knows
as COMPLETED. Skipped unless LIPSYNC_CLUSTER_TEST=1 (the Makefile's `cluster-test` sets it).

The overrides on the command line fit the profile to this cluster: no account
(`--slurm-no-account`; accounting is off), job states from squeue (`--slurm-status-command
squeue`, the executor's documented alternative to sacct; MinJobAge keeps finished jobs
visible), a short first poll, and the thread count of the local run for the rules the
profile gives 4 (a 2-CPU node cannot hold them; equal threads give equal floating point).
"""

import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from lipsync.faults import digests
from workflow_helpers import REPO, SNAKEMAKE

pytestmark = pytest.mark.skipif(os.environ.get("LIPSYNC_CLUSTER_TEST") != "1",
                                reason="a real SLURM cluster: run `make cluster-test` (root)")

SENTENCES = 4
CLUSTER_ARGS = ("--slurm-no-account", "--slurm-status-command", "squeue",
                "--slurm-init-seconds-before-status-checks", "2", "--set-threads", "keyshapes=2", "crossmap=2")
_SUBMITTED = re.compile(r"Job (\d+) has been submitted with SLURM jobid (\d+)")


@pytest.fixture(scope="module")
def cluster():
    # not under pytest's private (0700) temporary folder: munged runs as the munge user
    state = Path(tempfile.mkdtemp(prefix="lipsync-slurm-"))
    state.chmod(0o755)
    script = REPO / "scripts" / "slurm-cluster.sh"
    try:
        subprocess.run(["bash", str(script), "start", str(state)], check=True, timeout=600)
        yield {"SLURM_CONF": str(state / "slurm.conf")}
    finally:
        subprocess.run(["bash", str(script), "stop", str(state)], check=True, timeout=120)
        shutil.rmtree(state, ignore_errors=True)


def _run(work, profile, *args, env=None):
    work.mkdir(parents=True)
    # the performer alone: the cluster path is the same for the ICT head of the default run
    (work / "config.yaml").write_text(f"demo: {{sentences: {SENTENCES}}}\ncharacters: [performer]\n")
    full_env = dict(os.environ, SNAKEMAKE_OUTPUT_CACHE=str(work / "cache"), **(env or {}))
    cmd = [str(SNAKEMAKE), "--snakefile", str(REPO / "Snakefile"), "--directory", str(work),
           "--profile", str(REPO / "profiles" / profile), "--configfile", str(work / "config.yaml"), *args]
    start = time.monotonic()
    proc = subprocess.run(cmd, cwd=work, env=full_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          timeout=5400)
    seconds = time.monotonic() - start
    (work / "snakemake.log").write_text(proc.stdout)
    assert proc.returncode == 0, proc.stdout[-6000:]
    return proc.stdout, seconds


def test_demo_through_slurm_equals_the_local_run(cluster, tmp_path):
    local_out, local_s = _run(tmp_path / "local", "default", "--cores", "2")
    slurm_out, slurm_s = _run(tmp_path / "slurm", "slurm", *CLUSTER_ARGS, env=cluster)

    submitted = dict(_SUBMITTED.findall(slurm_out))
    remote = [rule for rule in re.findall(r"^rule (\S+):$", slurm_out, flags=re.M) if rule != "all"]
    assert remote and len(submitted) == len(remote), (remote, submitted)
    states = subprocess.run(["squeue", "--states=all", "--noheader", "--format=%i|%T"], env={**os.environ, **cluster},
                            stdout=subprocess.PIPE, text=True, check=True).stdout
    known = dict(line.split("|") for line in states.split())
    assert all(known.get(jobid) == "COMPLETED" for jobid in submitted.values()), (submitted, known)

    # the cluster jobs stored the cached rules' outputs (with checksums) in the run's cache
    assert len(list((tmp_path / "slurm" / "cache" / "checksums").glob("*.sha256"))) >= 8

    local, slurm = digests(tmp_path / "local" / "results"), digests(tmp_path / "slurm" / "results")
    differing = sorted(k for k in set(local) | set(slurm) if local.get(k) != slurm.get(k))
    summary = {"sentences": SENTENCES, "local_run_s": round(local_s, 1), "slurm_run_s": round(slurm_s, 1),
               "slurm_jobs": len(submitted), "slurm_job_ids": sorted(map(int, submitted.values())),
               "outputs_compared": len(local), "differing_outputs": differing}
    print("\ncluster test:", json.dumps(summary, indent=2))
    report = os.environ.get("LIPSYNC_CLUSTER_REPORT")
    if report:
        Path(report).parent.mkdir(parents=True, exist_ok=True)
        Path(report).write_text(json.dumps(summary, indent=2) + "\n")
    assert differing == []
