# SLURM cluster runs: `snakemake --profile profiles/slurm` (needs snakemake-executor-plugin-slurm,
# installed with the project). Resources per rule (the per-batch rules, whose names carry
# their batch, set theirs in workflow/rules/extract_frames.smk and utterances.smk); adjust
# partition/account to your site, e.g.
#   default-resources: [slurm_partition=short, slurm_account=myproject]
executor: slurm
jobs: 100
latency-wait: 60
retries: 1
scheduler: greedy
cache: []
max-checksum-file-size: 1000000000
# After a crash, rerun the jobs that were killed (their outputs are incomplete).
rerun-incomplete: true
printshellcmds: true
show-failed-logs: true
default-resources:
  mem_mb: 2000
  runtime: 30
  cpus_per_task: 1
set-resources:
  keyshapes:
    mem_mb: 12000
    runtime: 60
  crossmap:
    mem_mb: 8000
    runtime: 120
set-threads:
  keyshapes: 4
  crossmap: 4
