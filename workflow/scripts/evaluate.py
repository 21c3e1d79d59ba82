"""Rule evaluate: the fitted models and the baselines against the held-out clips."""

import json

from lipsync.atomic import write_text
from lipsync.crossmap import build_meshik, load_crossmap
from lipsync.evaluation import evaluate, load_eval_clips
from lipsync.keyshapes import load_keyshapes
from lipsync.models import load_model
from lipsync.runlog import logged
from lipsync.sculpts import load_sculpts

with logged(snakemake.log[0]) as log:
    inp, par = snakemake.input, snakemake.params
    models = {kind: load_model(path) for kind, path in zip(par.kinds, inp.models)}
    keyshapes = load_keyshapes(inp.keyshapes)
    sculpts = load_sculpts(inp.sculpts)
    clips = load_eval_clips(par.clips, load_crossmap(inp.crossmap), *(dict(zip(par.clips, files)) for files in
                                                                      (inp.frames, inp.alignments, inp.audio)))
    character = {}
    if len(sculpts["landmarks"]) == 68:  # the character's iBUG-68 points: 48-67 are the lips
        character = {"ik": build_meshik(sculpts), "lip_ids": sculpts["landmarks"][48:68],
                     "mm_per_unit": float(sculpts["meters_per_unit"]) * 1000.0}
    result = evaluate(clips, models, keyshapes.canonical_, keyshapes.neutral_index_, **character)
    result["character"] = str(sculpts["name"])
    write_text(snakemake.output.json, json.dumps(result, indent=1) + "\n")
    write_text(snakemake.output.markdown, result["markdown"])
    log.info("\n%s", result["markdown"])
