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
    """Training set: NNLS blend weights of every frame over the key-shapes (Eq. 1), one TSV
    per clip. One job for all clips: a frame's fit takes far less time than a job's start.
    The frames come through the batch manifests (lipsync.batches)."""
    input:
        frames=[frames_manifest(b) for b in CLIP_BATCHES],
        keyshapes=f"{RESULTS}/keyshapes/keyshapes.npz",
    output:
        weights=expand(f"{RESULTS}/weights/{{clip}}.tsv", clip=CLIPS),
    params:
        code=code_hash("fit_weights"),
        clips=CLIPS,
    benchmark:
        f"{RESULTS}/benchmarks/fit_weights.tsv"
    log:
        f"{RESULTS}/logs/fit_weights.log",
    script:
        "../scripts/fit_weights.py"
