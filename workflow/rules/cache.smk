# The between-workflow output cache (`cache: True` rules, `--cache`, $SNAKEMAKE_OUTPUT_CACHE),
# with every restored output checked against the checksum recorded when it was stored.
#
# Snakemake 9.27's own cache (snakemake/caching/local.py) records no checksum and restores an
# output as a symlink to the cache file, made writable by everyone (0666): a damaged entry
# is handed back forever, and editing a result edits the cache of every clone. It has no
# extension point, so this file puts a subclass in its place (the class Snakemake's
# `Workflow._prepare_dag` instantiates, looked up in `snakemake.workflow` at that moment).
# The subclass keeps Snakemake's provenance hash and file names and stores entries with
# lipsync.cache_entries: read-only files (0444) with a sha256sum-style checksum file, and
# restores them as *copies*, verified byte by byte on the way. Copies, not read-only links:
# a link's target can still be changed by its owner (and by root, who ignores modes), and
# a file a user opens from results/ in a DCC tool and saves must stay theirs. The cost is
# the disk space of a second copy and one read and write of each restored file.
# A corrupt entry is reported (the output and the cache file), discarded, and the job runs
# again in the same invocation (Snakemake's cache miss path), which stores a fresh entry.

import os

import snakemake.workflow
from snakemake.caching.local import OutputFileCache as _SnakemakeOutputFileCache
from snakemake.exceptions import WorkflowError
from snakemake.logging import logger

from lipsync import cache_entries

# A location the user sets wins; otherwise one per user, shared by every clone.
os.environ.setdefault(
    "SNAKEMAKE_OUTPUT_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "lipsync", "snakemake-output")
)
os.makedirs(os.environ["SNAKEMAKE_OUTPUT_CACHE"], exist_ok=True)
OUTPUT_CACHE = os.environ["SNAKEMAKE_OUTPUT_CACHE"]

# A bare `--cache` (every eligible rule: the profiles' `cache: []`) is an empty list, which
# Snakemake 9.27 leaves off the command line of the jobs it submits to a cluster, so that
# cluster jobs would neither restore nor store anything. The main process says it through
# the environment, which the jobs inherit (sbatch --export=ALL, srun), and they turn it on.
_CACHE_ON = "LIPSYNC_OUTPUT_CACHE_ON"
if workflow.is_main_process:
    os.environ[_CACHE_ON] = "1" if workflow.workflow_settings.cache is not None else "0"
elif os.environ.get(_CACHE_ON) == "1" and workflow.workflow_settings.cache is None:
    workflow.workflow_settings.cache = []


class VerifiedOutputFileCache(_SnakemakeOutputFileCache):
    """Snakemake's local output cache, with checksums and restored copies (see above)."""

    async def _entry(self, job):
        key = await self.provenance_hash_map.get_provenance_hash(job)
        return key, await self.get_outputfiles_and_cachefiles(job)

    async def exists(self, job):
        key, files = await self._entry(job)
        return cache_entries.entry_exists(self.path, key, files)

    async def fetch(self, job):
        key, files = await self._entry(job)
        if cache_entries.entry_exists(self.path, key, files):
            logger.info(f"Restoring the outputs of rule {job.rule.name} from cache entry {key}.")
        try:
            cache_entries.restore_entry(self.path, key, files)
        except cache_entries.EntryMissing:
            self.raise_cache_miss_exception(job)
        except cache_entries.CorruptEntry as exc:
            logger.error(f"lipsync: {exc}; discarded the entry, rule {job.rule.name} runs again")
            cache_entries.discard_entry(self.path, key, files)
            self.raise_cache_miss_exception(job)
        for output, entry in files:
            logger.info(f"Restored output file {output} from cache {entry} (checksum verified).")

    async def store(self, job):
        key, files = await self._entry(job)
        logger.info(f"Storing the outputs of rule {job.rule.name} in cache entry {key}.")
        try:
            cache_entries.store_entry(self.path, key, files)
        except OSError as exc:
            raise WorkflowError(f"cannot store the outputs of rule {job.rule.name} in the cache {self.path}", exc)
        for output, entry in files:
            logger.info(f"Stored output file {output} in cache as {entry}.")


if not isinstance(getattr(snakemake.workflow, "LocalOutputFileCache", None), type):
    raise WorkflowError(
        "lipsync's verified output cache replaces snakemake.workflow.LocalOutputFileCache, which this "
        "Snakemake version does not have; install the version in uv.lock (uv sync --frozen)"
    )
snakemake.workflow.LocalOutputFileCache = VerifiedOutputFileCache
