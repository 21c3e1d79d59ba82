"""Rule synthesize: phone timings + phoneme model -> weight trajectory (Eq. 2)."""

import json

import numpy as np

from lipsync.alignment import read_textgrid
from lipsync.atomic import save_npz
from lipsync.phonemes import PhonemeModel
from lipsync.runlog import logged
from lipsync.synthesis import synthesize_trajectory

with logged(snakemake.log[0]) as log:
    opts = snakemake.params.synthesis
    alignment = read_textgrid(snakemake.input.textgrid)
    model = PhonemeModel.load(snakemake.input.model)
    lam = json.loads(open(snakemake.input.smoothing).read())["lambda"]
    fps = float(opts["fps"])
    weights = synthesize_trajectory(alignment, model, fps=fps, lam=lam, order=opts["order"],
                                    source=snakemake.wildcards.utt)
    save_npz(snakemake.output[0], weights=weights, fps=np.asarray(fps), lam=np.asarray(lam),
             time=np.arange(len(weights)) / fps, duration=np.asarray(alignment.duration))
    log.info("%d frames at %g fps, lambda %g", len(weights), fps, lam)
