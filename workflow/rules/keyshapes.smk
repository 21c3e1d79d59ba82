rule keyshapes:
    """Training set: Affinity Propagation key-shapes, contact sheet, reconstruction metrics."""
    input:
        frames=expand(f"{RESULTS}/frames/{{clip}}.npz", clip=CLIPS),
    output:
        multiext(
            f"{RESULTS}/keyshapes/keyshapes", keyshapes=".npz", contact_sheet=".contact_sheet.png", metrics=".metrics.json"
        ),
    cache: True
    params:
        code=code_hash("keyshapes"),
        settings=settings("keyshapes"),
        clips=CLIPS,
    threads: workflow.cores
    log:
        f"{RESULTS}/logs/keyshapes.log",
    script:
        "../scripts/keyshapes.py"


rule fit_weights:
    """Per clip: NNLS blend weights of every frame over the key-shapes (Eq. 1)."""
    input:
        frames=f"{RESULTS}/frames/{{clip}}.npz",
        keyshapes=rules.keyshapes.output.keyshapes,
    output:
        weights=f"{RESULTS}/weights/{{clip}}.tsv",
    params:
        code=code_hash("fit_weights"),
    log:
        f"{RESULTS}/logs/fit_weights/{{clip}}.log",
    script:
        "../scripts/fit_weights.py"
