rule evaluate:
    """Per character: synthesis against held-out training clips (every 10th clip in sorted
    order), with the closed-mouth, step and linear baselines."""
    input:
        crossmap=f"{RESULTS}/crossmap/{{character}}/crossmap.npz",
        sculpts=f"{RESULTS}/characters/{{character}}/sculpts.npz",
        keyshapes=f"{RESULTS}/keyshapes/keyshapes.npz",
        frames=expand(f"{RESULTS}/frames/{{clip}}.npz", clip=CLIPS),
        alignments=expand(f"{RESULTS}/alignment/{{clip}}.TextGrid", clip=CLIPS),
    output:
        multiext(f"{RESULTS}/evaluation/{{character}}/evaluation", json=".json", markdown=".md"),
    cache: True
    params:
        # Snakemake's cache hash leaves wildcards out: without this, characters whose inputs
        # come from one upstream job would share one cache entry
        character="{character}",
        code=code_hash("evaluate"),
        clips=CLIPS,
        synthesis=settings("synthesis"),
        every=config["evaluation"]["hold_out_every"],
    log:
        f"{RESULTS}/logs/evaluate/{{character}}.log",
    script:
        "../scripts/evaluate.py"
