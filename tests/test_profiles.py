"""The Snakemake profiles: the cluster profile parses and its per-rule settings name real rules."""

import yaml

from workflow_helpers import REPO, run_snakemake


def _rules(tmp_path, profile):
    out = run_snakemake(tmp_path, "--list-rules", profile=profile).stdout
    return {line.split()[0] for line in out.splitlines() if line and not line.startswith(" ")}


def test_slurm_profile_dry_run(tmp_path):
    out = run_snakemake(tmp_path, "-n", profile="slurm").stdout
    assert "This was a dry-run" in out
    crossmap = out[out.index("rule crossmap:"):].split("\n\n")[0]
    assert "mem_mb=8000" in crossmap and "runtime=120" in crossmap
    # a per-batch rule takes its resources from the rule (its name carries the batch)
    frames = out[out.index("rule extract_frames_"):].split("\n\n")[0]
    assert "mem_mb=3000" in frames and "runtime=20" in frames


def test_slurm_profile_names_existing_rules(tmp_path):
    # Snakemake ignores set-resources for a rule name it does not know, silently
    profile = yaml.safe_load((REPO / "profiles" / "slurm" / "config.yaml").read_text())
    rules = _rules(tmp_path, "slurm")
    assert {"crossmap", "keyshapes", "all"} <= rules
    for key in ("set-resources", "set-threads"):
        named = set(profile.get(key, {}))
        assert named, key
        assert named <= rules, f"{key} names no rule: {sorted(named - rules)}"
