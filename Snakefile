# lipsync: learn an actor's visual speech from video, animate a 3D character.
# `snakemake --profile profiles/default` builds everything; see README.md.

from snakemake.utils import min_version, validate

min_version("9.0")


configfile: "config.yaml"


validate(config, "workflow/schemas/config.schema.yaml")


include: "workflow/rules/common.smk"
include: "workflow/rules/demo.smk"
include: "workflow/rules/extract_frames.smk"
include: "workflow/rules/align_phonemes.smk"


rule all:
    default_target: True
    input:
        expand(f"{RESULTS}/frames/{{clip}}.npz", clip=CLIPS),
        expand(f"{RESULTS}/alignment/{{clip}}.TextGrid", clip=CLIPS),
