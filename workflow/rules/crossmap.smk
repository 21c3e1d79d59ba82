rule crossmap:
    """Per character, all training clips in one job (MeshIK is factored once):
    MeshIK weights of every training frame, and summary metrics."""
    input:
        sculpts=rules.sculpt.output.sculpts,
        weights=expand(f"{RESULTS}/weights/{{clip}}.tsv", clip=CLIPS),
    output:
        tables=expand(f"{RESULTS}/crossmap/{{{{character}}}}/{{clip}}.tsv", clip=CLIPS),
        metrics=f"{RESULTS}/crossmap/{{character}}/metrics.json",
    params:
        code=code_hash("crossmap"),
        clips=CLIPS,
    threads: workflow.cores
    log:
        f"{RESULTS}/logs/crossmap/{{character}}.log",
    script:
        "../scripts/crossmap.py"
