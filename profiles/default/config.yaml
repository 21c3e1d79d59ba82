# Local runs: `snakemake --profile profiles/default` (the Makefile's `run` uses it).
cores: all
scheduler: greedy
keep-going: false
printshellcmds: true
show-failed-logs: true
