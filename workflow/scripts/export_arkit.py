"""Rule export_arkit: trajectory + ARKit-drafted sculpts -> ARKit-named weights per frame."""

import numpy as np

from lipsync.characters import load_sculpts
from lipsync.runlog import logged
from lipsync.weights_export import arkit_weights, write_arkit_csv

with logged(snakemake.log[0]):
    sculpts = load_sculpts(snakemake.input.sculpts)
    trajectory = np.load(snakemake.input.trajectory)
    weights = arkit_weights(trajectory["weights"], sculpts["weights"])
    names = [str(n) for n in sculpts["weight_names"]]
    write_arkit_csv(snakemake.output[0], weights, names, float(trajectory["fps"]))
