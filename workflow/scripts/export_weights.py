"""Rule export_weights: trajectory -> per-frame key-shape weights as CSV and JSON."""

import numpy as np

from lipsync.runlog import logged
from lipsync.weights_export import sculpt_names, write_weights_csv, write_weights_json

with logged(snakemake.log[0]):
    trajectory = np.load(snakemake.input.trajectory)
    weights, fps = trajectory["weights"], float(trajectory["fps"])
    names = sculpt_names(weights.shape[1])
    write_weights_csv(snakemake.output.csv, weights, names, fps)
    write_weights_json(snakemake.output.json, weights, names, fps)
