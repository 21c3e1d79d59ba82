USD_EXT = config["export"]["format"]


rule export_usd:
    """Per utterance and character: the animated mesh (nonlinear blend + Poisson solve)
    as USD with the audio."""
    input:
        trajectory=rules.synthesize.output[0],
        sculpts=rules.sculpt.output.sculpts,
        wav=rules.align_utterance.output.wav,
        model=rules.phoneme_model.output.model,
    output:
        f"{RESULTS}/usd/{{character}}/{{utt}}.{USD_EXT}",
    params:
        code=code_hash("export_usd"),
        export=settings("export"),
        text=lambda wc: UTTERANCES[wc.utt].text or UTTERANCES[wc.utt].transcript or "",
    log:
        f"{RESULTS}/logs/export_usd/{{character}}/{{utt}}.log",
    script:
        "../scripts/export_usd.py"


rule export_weights:
    """Per utterance and character: the key-shape weights per frame as CSV and JSON."""
    input:
        trajectory=rules.synthesize.output[0],
    output:
        csv=f"{RESULTS}/weights_export/{{character}}/{{utt}}.csv",
        json=f"{RESULTS}/weights_export/{{character}}/{{utt}}.json",
    params:
        code=code_hash("export_usd"),
    log:
        f"{RESULTS}/logs/export_weights/{{character}}/{{utt}}.log",
    script:
        "../scripts/export_weights.py"


rule export_arkit:
    """Per utterance, for characters drafted from an ARKit rig: ARKit-named weights per frame."""
    input:
        trajectory=rules.synthesize.output[0],
        sculpts=rules.sculpt.output.sculpts,
    output:
        f"{RESULTS}/weights_export/{{character}}/{{utt}}.arkit.csv",
    params:
        code=code_hash("export_usd"),
    log:
        f"{RESULTS}/logs/export_arkit/{{character}}/{{utt}}.log",
    script:
        "../scripts/export_arkit.py"


rule preview:
    """Per utterance and character: an MP4 of the character rendered headless, with sound."""
    input:
        usd=f"{RESULTS}/usd/{{character}}/{{utt}}.{USD_EXT}",
        sculpts=rules.sculpt.output.sculpts,
        wav=rules.align_utterance.output.wav,
    output:
        f"{RESULTS}/preview/{{character}}/{{utt}}.mp4",
    params:
        code=code_hash("preview"),
        preview=settings("preview"),
    log:
        f"{RESULTS}/logs/preview/{{character}}/{{utt}}.log",
    script:
        "../scripts/preview.py"
