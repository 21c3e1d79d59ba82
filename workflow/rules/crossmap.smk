rule crossmap:
    """Per character, all training clips in one job and one MeshIK solve (factored once, the
    frames in lanes over the job's threads): MeshIK weights of every training frame (one NPZ,
    lipsync.crossmap) and summary metrics."""
    input:
        sculpts=f"{RESULTS}/characters/{{character}}/sculpts.npz",
        weights=expand(f"{RESULTS}/weights/{{clip}}.tsv", clip=CLIPS),
    output:
        multiext(f"{RESULTS}/crossmap/{{character}}/crossmap", weights=".npz", metrics=".metrics.json"),
    cache: True
    params:
        # Snakemake's cache hash leaves wildcards out: without this, every character whose inputs
        # come from one upstream job (e.g. the demo corpus) would share one cache entry
        character="{character}",
        code=code_hash("crossmap"),
        clips=CLIPS,
        # the ridge strength and tolerance change the weights: a param re-keys the cache
        settings=settings("crossmap"),
    threads: workflow.cores
    log:
        f"{RESULTS}/logs/crossmap/{{character}}.log",
    script:
        "../scripts/crossmap.py"


rule crossmap_table:
    """Per character: the cross-mapped weights as one TSV per clip, for people and other tools."""
    input:
        f"{RESULTS}/crossmap/{{character}}/crossmap.npz",
    output:
        expand(f"{RESULTS}/crossmap/{{{{character}}}}/{{clip}}.tsv", clip=CLIPS),
    params:
        code=code_hash("crossmap_table"),
        clips=CLIPS,
    log:
        f"{RESULTS}/logs/crossmap_table/{{character}}.log",
    script:
        "../scripts/crossmap_table.py"
