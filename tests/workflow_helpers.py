"""Run the Snakemake workflow in a temporary folder, as the rule-level tests do."""

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SNAKEMAKE = Path(sys.executable).with_name("snakemake")


def run_snakemake(workdir, *args, config_file=None, check=True, cache_dir=None, timeout=1800, src=REPO, env=None,
                  profile="default"):
    """Run ``snakemake`` on the project's Snakefile with ``workdir`` as working directory.

    Parameters
    ----------
    workdir : Path
        Holds the outputs (``results/``) and Snakemake's metadata.
    *args : str
        More command-line arguments (targets, ``-n``, ``--config ...``).
    config_file : Path, optional
        Passed as ``--configfile``.
    check : bool
        Raise ``AssertionError`` with the output if Snakemake fails.
    cache_dir : Path, optional
        ``SNAKEMAKE_OUTPUT_CACHE``; default a ``cache`` folder inside ``workdir`` so tests
        never share the user's cache.
    src : Path
        The folder holding the Snakefile and profiles (default: this repository).
    env : dict, optional
        More environment variables.
    profile : str
        The profile under ``src/profiles`` (``default`` or ``slurm``).

    Returns
    -------
    subprocess.CompletedProcess
        With ``stdout`` holding stdout and stderr together.
    """
    workdir, src = Path(workdir), Path(src)
    full_env = dict(os.environ)
    full_env["SNAKEMAKE_OUTPUT_CACHE"] = str(cache_dir or workdir / "cache")
    full_env.update(env or {})
    cmd = [
        str(SNAKEMAKE), "--snakefile", str(src / "Snakefile"), "--directory", str(workdir),
        "--profile", str(src / "profiles" / profile), "--cores", "2",
    ]
    # targets before --configfile: Snakemake would read them as more config files
    cmd += list(args)
    if config_file is not None:
        cmd += ["--configfile", str(config_file)]
    proc = subprocess.run(cmd, cwd=workdir, env=full_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"snakemake failed ({proc.returncode}):\n{proc.stdout[-6000:]}")
    return proc
