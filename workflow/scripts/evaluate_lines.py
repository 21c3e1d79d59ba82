"""Rule evaluate_lines: the animated lines of held-out clips against the clips' video."""

import json

from lipsync.atomic import write_text
from lipsync.crossmap import build_meshik, load_crossmap
from lipsync.evaluation import evaluate_lines, load_eval_clips
from lipsync.keyshapes import load_keyshapes
from lipsync.runlog import logged
from lipsync.sculpts import load_sculpts
from lipsync.trajectories import read_trajectory

with logged(snakemake.log[0]) as log:
    inp, par = snakemake.input, snakemake.params
    keyshapes = load_keyshapes(inp.keyshapes)
    sculpts = load_sculpts(inp.sculpts)
    # the line's own alignment and audio (what the workflow animated), the clip's frames
    clips = load_eval_clips(par.lines, load_crossmap(inp.crossmap), *(dict(zip(par.lines, files)) for files in
                                                                      (inp.frames, inp.alignments, inp.audio)))
    kept = {c.clip for c in clips}
    trajectories = [read_trajectory(p)[:2] for line, p in zip(par.lines, inp.trajectories) if line in kept]
    character = {}
    if len(sculpts["landmarks"]) == 68:
        character = {"ik": build_meshik(sculpts), "lip_ids": sculpts["landmarks"][48:68],
                     "mm_per_unit": float(sculpts["meters_per_unit"]) * 1000.0}
    result = evaluate_lines(clips, trajectories, f"{par.kind} (workflow)", keyshapes.canonical_,
                            keyshapes.neutral_index_, **character)
    write_text(snakemake.output.json, json.dumps(result, indent=1) + "\n")
    write_text(snakemake.output.markdown, result["markdown"])
    log.info("\n%s", result["markdown"])
