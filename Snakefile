# lipsync: learn an actor's visual speech from video, animate a 3D character.
# `snakemake --profile profiles/default` builds everything; see README.md.

import os

from snakemake.utils import min_version, validate

min_version("9.0")


configfile: os.path.join(workflow.basedir, "config.yaml")


validate(config, "workflow/schemas/config.schema.yaml")


# Between-workflow cache of the expensive rules (`cache: True`; the profiles pass --cache),
# checked against checksums; then what a crashed run left behind is cleared.
include: "workflow/rules/cache.smk"
include: "workflow/rules/recovery.smk"
include: "workflow/rules/common.smk"
include: "workflow/rules/demo.smk"
include: "workflow/rules/extract_frames.smk"
include: "workflow/rules/align_phonemes.smk"
include: "workflow/rules/keyshapes.smk"
include: "workflow/rules/sculpt.smk"
include: "workflow/rules/crossmap.smk"
include: "workflow/rules/model.smk"
include: "workflow/rules/utterances.smk"
include: "workflow/rules/evaluate.smk"
include: "workflow/rules/report.smk"


def final_outputs():
    # The report depends on every batch's manifest, which lists the batch's per-utterance
    # files. Snakemake reruns a job only for missing files that something asks for, and asking
    # for all of them costs it a search per file in DAG building (`python -m lipsync.bench
    # batch` times the DAG of 10,000 lines): so only files missing from batches that ran are
    # asked for, and such a batch is rerun.
    return [
        rules.report.output[0],
        rules.keyshapes.output.metrics,
        *expand(f"{RESULTS}/crossmap/{{character}}/crossmap.metrics.json", character=CHARACTERS),
        *expand(f"{RESULTS}/characters/{{character}}/sculpt_request", character=CHARACTERS),
        *missing_batch_files(),
    ]


rule all:
    default_target: True
    input:
        final_outputs(),
