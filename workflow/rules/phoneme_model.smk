rule phoneme_model:
    """Per character: Gaussian model (mean, diagonal covariance) of the MeshIK weights per
    phoneme, with viseme fallback; a plot of the means."""
    input:
        crossmap=f"{RESULTS}/crossmap/{{character}}/crossmap.npz",
        labels=expand(f"{RESULTS}/alignment/{{clip}}.labels.tsv", clip=CLIPS),
    output:
        multiext(f"{RESULTS}/model/{{character}}/phonemes", model=".json", plot=".png"),
    cache: True
    params:
        # Snakemake's cache hash leaves wildcards out: without this, every character whose inputs
        # come from one upstream job (e.g. the demo corpus) would share one cache entry
        character="{character}",
        clips=CLIPS,
        code=code_hash("phoneme_model"),
        min_frames=config["synthesis"]["min_frames"],
    log:
        f"{RESULTS}/logs/phoneme_model/{{character}}.log",
    script:
        "../scripts/phoneme_model.py"


rule choose_lambda:
    """Per character: the smoothness weight, given or cross-validated over training clips."""
    input:
        crossmap=f"{RESULTS}/crossmap/{{character}}/crossmap.npz",
        alignments=expand(f"{RESULTS}/alignment/{{clip}}.TextGrid", clip=CLIPS),
    output:
        f"{RESULTS}/model/{{character}}/smoothing.json",
    cache: True
    params:
        character="{character}",  # see phoneme_model
        code=code_hash("choose_lambda"),
        synthesis=settings("synthesis"),
        clips=CLIPS,
    log:
        f"{RESULTS}/logs/choose_lambda/{{character}}.log",
    script:
        "../scripts/choose_lambda.py"
