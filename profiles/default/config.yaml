# Local runs; Snakemake picks this profile up by itself in the project folder, so a
# plain `snakemake` uses it (the Makefile's `run` names it explicitly).
cores: all
scheduler: greedy
# Cache the rules marked `cache: True` (location: $SNAKEMAKE_OUTPUT_CACHE, see workflow/rules/cache.smk).
cache: []
# Compare inputs by content at any size, so `touch` alone reruns nothing.
max-checksum-file-size: 1000000000
# After a crash, rerun the jobs that were killed (their outputs are incomplete).
rerun-incomplete: true
printshellcmds: true
show-failed-logs: true
