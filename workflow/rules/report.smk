rule report:
    """The run: one self-contained HTML page with the pictures, metrics and links."""
    input:
        contact_sheet=rules.keyshapes.output.contact_sheet,
        keyshape_metrics=rules.keyshapes.output.metrics,
        sculpt_sheets=expand(f"{RESULTS}/characters/{{character}}/sculpt_sheet.png", character=CHARACTERS),
        crossmap_metrics=expand(f"{RESULTS}/crossmap/{{character}}/crossmap.metrics.json", character=CHARACTERS),
        phoneme_plots=expand(f"{RESULTS}/model/{{character}}/phonemes.png", character=CHARACTERS),
        trajectories=expand(f"{RESULTS}/trajectories/{{character}}/{{utt}}.npz", character=CHARACTERS, utt=UTTERANCES),
        textgrids=expand(f"{RESULTS}/utterances/{{utt}}.TextGrid", utt=UTTERANCES),
        usd=expand(f"{RESULTS}/usd/{{character}}/{{utt}}.{USD_EXT}", character=CHARACTERS, utt=UTTERANCES),
        previews=expand(f"{RESULTS}/preview/{{character}}/{{utt}}.mp4", character=CHARACTERS, utt=UTTERANCES)
        if config["preview"]["enabled"]
        else [],
        evaluation=expand(f"{RESULTS}/evaluation/{{character}}/evaluation.json", character=CHARACTERS),
    output:
        f"{RESULTS}/report.html",
    params:
        code=code_hash("report"),
        characters=list(CHARACTERS),
        utterances={u.id: (u.text or u.transcript or "") for u in UTTERANCES.values()},
        bench_dir=f"{RESULTS}/bench",
        training=config["training"]["sheet"],
    log:
        f"{RESULTS}/logs/report.log",
    script:
        "../scripts/report.py"
