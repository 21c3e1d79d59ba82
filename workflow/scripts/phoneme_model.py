"""Rule phoneme_model: MeshIK weights + phone labels of all training frames -> Gaussian model."""

import numpy as np
import pandas as pd

from lipsync.crossmap import load_crossmap
from lipsync.errors import InputError
from lipsync.phonemes import PhonemeModel
from lipsync.runlog import logged

with logged(snakemake.log[0]) as log:
    crossmap = load_crossmap(snakemake.input.crossmap)
    weights, labels = [], []
    for clip, labels_path in zip(snakemake.params.clips, snakemake.input.labels):
        frames = crossmap[clip]
        phones = pd.read_csv(labels_path, sep="\t", keep_default_na=False)["phone"].to_numpy(str)
        if len(phones) != len(frames["weights"]):
            raise InputError(f"{len(phones)} phone labels for {len(frames['weights'])} frames of clip {clip}", labels_path)
        weights.append(frames["weights"][frames["valid"]])
        labels.append(phones[frames["valid"]])
    model = PhonemeModel(min_frames=snakemake.params.min_frames).fit(np.vstack(weights), np.concatenate(labels))
    model.save(snakemake.output.model)
    model.plot_means(snakemake.output.plot)
    log.info("%d phones from %d frames; fallbacks: %s", len(model.phones_), sum(map(len, labels)), model.fallback_)
