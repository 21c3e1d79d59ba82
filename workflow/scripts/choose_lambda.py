"""Rule choose_lambda: the smoothness weight λ, given in the config or cross-validated."""

import json

import numpy as np

from lipsync.alignment import read_textgrid
from lipsync.atomic import write_text
from lipsync.crossmap import clip_fps, fill_invalid, load_crossmap
from lipsync.phonemes import PhonemeModel
from lipsync.runlog import logged
from lipsync.synthesis import cross_validate_lambda

with logged(snakemake.log[0]) as log:
    opts = snakemake.params.synthesis
    result = {"order": opts["order"]}
    if opts["lambda"] == "auto":
        crossmap = load_crossmap(snakemake.input.crossmap)
        clips = []
        for clip, textgrid in zip(snakemake.params.clips, snakemake.input.alignments):
            frames = crossmap[clip]
            if frames["valid"].sum() < 2:
                continue
            # invalid frames (tracking gaps) are interpolated so every clip keeps its timing
            weights = fill_invalid(frames["weights"], frames["valid"])
            clips.append((read_textgrid(textgrid).phones, weights, clip_fps(frames["time"])))
        grid, rmse = cross_validate_lambda(
            clips, lambda: PhonemeModel(min_frames=opts["min_frames"]), order=opts["order"]
        )
        best = int(np.argmin(rmse))
        result.update({"lambda": float(grid[best]), "source": "cross-validation",
                       "grid": grid.tolist(), "rmse": rmse.tolist(), "clips": len(clips)})
        log.info("lambda %.4g chosen by cross-validation over %d clips", grid[best], len(clips))
    else:
        result.update({"lambda": float(opts["lambda"]), "source": "config"})
    write_text(snakemake.output[0], json.dumps(result, indent=2) + "\n")
