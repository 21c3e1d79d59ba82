from lipsync.player import BUNDLE, PLAYER_SCRIPT

REPORT_TRAJECTORIES = list(UTTERANCES)[:3]


def player_bundle(wildcards):
    """The report's 3D player, bundled by the set-up (`make env`: npm ci, npm run build)."""
    from snakemake.exceptions import WorkflowError

    path = os.path.join(workflow.basedir, BUNDLE)
    if not os.path.isfile(path):
        raise WorkflowError(f"the report's 3D player is not built ({path} is missing): run `make env` "
                            "(npm ci, npm run build), or set export: {gltf: false}")
    return [path]


rule report:
    """The run: one self-contained HTML page with the pictures, metrics and links."""
    input:
        contact_sheet=f"{RESULTS}/keyshapes/keyshapes.contact_sheet.png",
        keyshape_metrics=f"{RESULTS}/keyshapes/keyshapes.metrics.json",
        sculpt_sheets=expand(f"{RESULTS}/characters/{{character}}/sculpt_sheet.png", character=CHARACTERS),
        crossmap_metrics=expand(f"{RESULTS}/crossmap/{{character}}/crossmap.metrics.json", character=CHARACTERS),
        phoneme_plots=expand(f"{RESULTS}/model/{{character}}/phonemes.png", character=CHARACTERS),
        # the report plots the trajectories of the first few utterances and links every USD and
        # preview, through the batch manifests: asking for each of 10,000s of files by name costs
        # Snakemake a search of its batch rule's outputs per file when it builds the DAG
        trajectories=[trajectory_path(c, u) for c in CHARACTERS for u in REPORT_TRAJECTORIES],
        textgrids=[utterance_textgrid(u) for u in REPORT_TRAJECTORIES],
        animation=[animate_manifest(c, b) for c in CHARACTERS for b in UTTERANCE_BATCHES],
        previews=[preview_manifest(c, b) for c in CHARACTERS for b in UTTERANCE_BATCHES]
        if config["preview"]["enabled"]
        else [],
        evaluation=expand(f"{RESULTS}/evaluation/{{character}}/evaluation.json", character=CHARACTERS),
        evaluation_lines=expand(f"{RESULTS}/evaluation/{{character}}/lines.json", character=CHARACTERS)
        if HELD_OUT_LINES
        else [],
        player=player_bundle if EXPORT["gltf"] else [],
    output:
        report=f"{RESULTS}/report.html",
        player=[f"{RESULTS}/{PLAYER_SCRIPT}"] if EXPORT["gltf"] else [],
    params:
        code=code_hash("report"),
        characters=list(CHARACTERS),
        # the character of each animation (and preview) manifest, in their order
        manifest_characters=[c for c in CHARACTERS for b in UTTERANCE_BATCHES],
        utterances={u.id: (u.text or u.transcript or "") for u in UTTERANCES.values()},
        shown=REPORT_TRAJECTORIES,
        bench_dir=f"{RESULTS}/bench",
        training=config["training"]["sheet"],
        model_kind=MODEL_KIND,
        # lines that are training clips the models were fitted on: their previews beside the
        # real video are labelled as such
        seen=[u for u in UTTERANCES if u in TRAIN_CLIPS],
    benchmark:
        f"{RESULTS}/benchmarks/report.tsv"
    log:
        f"{RESULTS}/logs/report.log",
    script:
        "../scripts/report.py"
