rule phoneme_model:
    """Per character: Gaussian model (mean, diagonal covariance) of the MeshIK weights per
    phoneme, with viseme fallback; a plot of the means."""
    input:
        tables=expand(f"{RESULTS}/crossmap/{{{{character}}}}/{{clip}}.tsv", clip=CLIPS),
        labels=expand(f"{RESULTS}/alignment/{{clip}}.labels.tsv", clip=CLIPS),
    output:
        model=f"{RESULTS}/model/{{character}}/phonemes.json",
        plot=f"{RESULTS}/model/{{character}}/phoneme_means.png",
    params:
        code=code_hash("phoneme_model"),
        min_frames=config["synthesis"]["min_frames"],
    log:
        f"{RESULTS}/logs/phoneme_model/{{character}}.log",
    script:
        "../scripts/phoneme_model.py"


rule choose_lambda:
    """Per character: the smoothness weight, given or cross-validated over training clips."""
    input:
        tables=expand(f"{RESULTS}/crossmap/{{{{character}}}}/{{clip}}.tsv", clip=CLIPS),
        alignments=expand(f"{RESULTS}/alignment/{{clip}}.TextGrid", clip=CLIPS),
    output:
        f"{RESULTS}/model/{{character}}/smoothing.json",
    params:
        code=code_hash("phoneme_model"),
        synthesis=config["synthesis"],
    log:
        f"{RESULTS}/logs/choose_lambda/{{character}}.log",
    script:
        "../scripts/choose_lambda.py"
