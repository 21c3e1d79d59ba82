"""Rule evaluate: train on most clips, synthesize the held-out ones, compare with baselines."""

import json

import numpy as np

from lipsync.alignment import read_textgrid
from lipsync.atomic import write_text
from lipsync.sculpts import load_sculpts
from lipsync.crossmap import build_meshik, clip_fps, fill_invalid, load_crossmap
from lipsync.evaluation import EvalClip, character_lip_error, evaluate_clips, evaluation_markdown, held_out
from lipsync.keyshapes import load_keyshapes
from lipsync.phonemes import PhonemeModel
from lipsync.runlog import logged
from lipsync.synthesis import cross_validate_lambda, frame_phones

with logged(snakemake.log[0]) as log:
    opts = snakemake.params.synthesis
    crossmap = load_crossmap(snakemake.input.crossmap)
    keyshapes = load_keyshapes(snakemake.input.keyshapes)
    sculpts = load_sculpts(snakemake.input.sculpts)
    clips = snakemake.params.clips
    test_ids = set(held_out(clips, snakemake.params.every))
    phones = {c: read_textgrid(tg).phones for c, tg in zip(clips, snakemake.input.alignments)}
    frames = dict(zip(clips, snakemake.input.frames))
    train = [c for c in clips if c not in test_ids and crossmap[c]["valid"].sum() >= 2]

    def new_model():
        return PhonemeModel(min_frames=opts["min_frames"])

    model = new_model().fit(
        np.vstack([crossmap[c]["weights"][crossmap[c]["valid"]] for c in train]),
        np.concatenate([
            np.asarray(frame_phones(phones[c], clip_fps(crossmap[c]["time"]), len(crossmap[c]["time"])))[crossmap[c]["valid"]]
            for c in train
        ]),
    )
    if opts["lambda"] == "auto":  # chosen on the training clips only: the held-out ones stay unseen
        cv = [(phones[c], fill_invalid(crossmap[c]["weights"], crossmap[c]["valid"]), clip_fps(crossmap[c]["time"]))
              for c in train]
        grid, rmse = cross_validate_lambda(cv, new_model, order=opts["order"])
        lam = float(grid[int(np.argmin(rmse))])
    else:
        lam = float(opts["lambda"])
    eval_clips = []
    for c in sorted(test_ids):
        data = np.load(frames[c])
        eval_clips.append(EvalClip(
            clip=c, phones=phones[c], times=crossmap[c]["time"], fps=clip_fps(crossmap[c]["time"]),
            weights=np.where(crossmap[c]["valid"][:, None], crossmap[c]["weights"], np.nan),
            canonical=data["canonical"], interocular=float(data["interocular"]),
        ))
    table = evaluate_clips(eval_clips, model, keyshape_canonical=keyshapes.canonical_,
                           neutral_index=keyshapes.neutral_index_, lam=lam, order=opts["order"])
    landmarks = sculpts["landmarks"]
    if len(landmarks) == 68:
        lve = character_lip_error(build_meshik(sculpts), eval_clips, model, landmarks[48:68],
                                  neutral_index=keyshapes.neutral_index_, lam=lam, order=opts["order"],
                                  mm_per_unit=float(sculpts["meters_per_unit"]) * 1000.0)
        table["character_lve_mm2"] = [lve.get(m, np.nan) for m in table.index]
    result = {
        "character": str(sculpts["name"]), "lambda": lam, "train_clips": len(train),
        "held_out_clips": sorted(test_ids),
        "methods": {m: {k: (None if not np.isfinite(v) else float(v)) for k, v in row.items()}
                    for m, row in table.to_dict(orient="index").items()},
    }
    write_text(snakemake.output.json, json.dumps(result, indent=2) + "\n")
    write_text(snakemake.output.markdown, evaluation_markdown(table) + "\n")
    log.info("\n%s", evaluation_markdown(table))
