# After a crash (kill -9, power loss, out of memory), the documented command simply works again.
#
# Snakemake itself handles the outputs of killed jobs when asked (`rerun-incomplete: true` in
# the profiles) but not its lock: the killed run's `.snakemake/locks` make the next run stop
# with "Directory cannot be locked" until the user runs `--unlock`, which is unsafe while
# another run is live. So every main Snakemake process records itself here while it runs
# (`.snakemake/lipsync/runs/<host>~<pid>`, removed on exit). A record whose process has died
# on this host is a crashed run; when there are such records and no live one, the lock is
# stale and is removed. Records from other hosts are left alone (their processes cannot be
# checked from here), and so is a lock with no record at all (not a lipsync run).
#
# The temporary files of writers that died (lipsync.atomic names them after their host and
# process) are removed from results/ and the output cache at every start of a main process.

import atexit
import shutil
from pathlib import Path

from snakemake.logging import logger

from lipsync.atomic import host_name, remove_stale_temporaries, writer_running


def _recover_after_crash(results, cache, state=Path(".snakemake")):
    runs = state / "lipsync" / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    dead, live = [], []
    for record in runs.iterdir():
        host, _, pid = record.name.rpartition("~")
        running = not pid.isdigit() or writer_running(host, int(pid))
        (live if running else dead).append(record)
    locks = state / "locks"
    if dead and not live and locks.is_dir() and any(locks.iterdir()):
        shutil.rmtree(locks, ignore_errors=True)
        pids = ", ".join(r.name.rpartition("~")[2] for r in dead)
        logger.warning(f"lipsync: removed the lock of a Snakemake run that was killed (pid {pids})")
    for record in dead:
        record.unlink(missing_ok=True)
    for root in (results, cache):
        for path in remove_stale_temporaries(root):
            logger.warning(f"lipsync: removed {path}, left by a process that was killed")
    own = runs / f"{host_name()}~{os.getpid()}"
    own.touch()
    atexit.register(own.unlink, missing_ok=True)


if workflow.is_main_process:
    _recover_after_crash(config["results"], OUTPUT_CACHE)
