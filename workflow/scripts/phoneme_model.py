"""Rule phoneme_model: MeshIK weights + phone labels of all training frames -> Gaussian model."""

import numpy as np
import pandas as pd

from lipsync.crossmap import read_crossmap
from lipsync.phonemes import PhonemeModel
from lipsync.runlog import logged

with logged(snakemake.log[0]) as log:
    weights, labels = [], []
    for table_path, labels_path in zip(snakemake.input.tables, snakemake.input.labels):
        _, W, valid = read_crossmap(table_path)
        phones = pd.read_csv(labels_path, sep="\t", keep_default_na=False)["phone"].to_numpy(str)
        if len(phones) != len(W):
            raise ValueError(f"{labels_path}: {len(phones)} labels for {len(W)} frames in {table_path}")
        weights.append(W[valid])
        labels.append(phones[valid])
    model = PhonemeModel(min_frames=snakemake.params.min_frames).fit(np.vstack(weights), np.concatenate(labels))
    model.save(snakemake.output.model)
    model.plot_means(snakemake.output.plot)
    log.info("%d phones from %d frames; fallbacks: %s", len(model.phones_), sum(map(len, labels)), model.fallback_)
