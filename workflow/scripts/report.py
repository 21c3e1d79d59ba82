"""Rule report: every result of the run -> one HTML page."""

import json
from pathlib import Path

from lipsync.alignment import read_textgrid
from lipsync.batches import read_manifest
from lipsync.report import Trajectory, build_report
from lipsync.runlog import logged
from lipsync.trajectories import read_trajectory

with logged(snakemake.log[0]):
    inp, par = snakemake.input, snakemake.params
    characters = par.characters
    utterances = list(par.utterances)

    def per_character(files):
        return dict(zip(characters, files))

    trajectories = []
    paths = iter(inp.trajectories)
    for character in characters:
        for utt, textgrid in zip(par.shown, inp.textgrids):
            weights, fps, _ = read_trajectory(next(paths))
            trajectories.append(Trajectory(id=f"{character}: {utt}", weights=weights, fps=fps,
                                           phones=read_textgrid(textgrid).phones))
    # the batch manifests (per character, then per batch) list every USD file and preview; the
    # page only links them, so their digests are not checked (that would read every file of the run)
    def listed(manifests, kind):
        files = {}
        for character, path in zip(par.manifest_characters, manifests, strict=True):
            for utt, entry in read_manifest(path, check=False).items():
                files[character, utt] = entry[kind]
        return files

    usd = listed(inp.animation, "usd")
    gltf = listed(inp.animation, "gltf") if inp.player else {}
    previews = listed(inp.previews, "preview") if inp.previews else {}
    rows = []
    for character in characters:
        for utt in utterances:
            row = {"id": utt, "character": character, "text": par.utterances[utt], "usd": usd[character, utt]}
            if utt in par.seen:
                row["note"] = "a training clip: the models were fitted on it"
            if previews:
                row["preview"] = previews[character, utt]
            if gltf:
                row["gltf"] = gltf[character, utt]
            rows.append(row)
    evaluation = {c: json.loads(Path(p).read_text()) for c, p in per_character(inp.evaluation).items()}
    lines = {c: json.loads(Path(p).read_text()) for c, p in per_character(inp.evaluation_lines).items()}
    build_report(
        snakemake.output.report,
        title="lipsync run",
        summary={"training sheet": par.training, "characters": ", ".join(characters), "utterances": len(utterances),
                 "mouth model": par.model_kind},
        contact_sheet=inp.contact_sheet,
        keyshape_metrics=json.loads(Path(inp.keyshape_metrics).read_text()),
        sculpt_sheets=per_character(inp.sculpt_sheets),
        crossmap_metrics={c: json.loads(Path(p).read_text()) for c, p in per_character(inp.crossmap_metrics).items()},
        phoneme_plot=inp.phoneme_plots[0],
        trajectories=trajectories,
        models=evaluation,
        model_lines=lines,
        chosen_model=par.model_kind,
        bench=sorted(str(p) for p in Path(par.bench_dir).glob("*.json")),
        utterances=rows,
        player_script=inp.player[0] if inp.player else None,
    )
