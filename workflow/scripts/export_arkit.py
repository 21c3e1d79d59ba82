"""Rule export_arkit: trajectory + ARKit-drafted sculpts -> ARKit-named weights per frame."""

import numpy as np

from lipsync.characters import load_sculpts
from lipsync.runlog import logged
from lipsync.weights_export import write_arkit_csv

with logged(snakemake.log[0]):
    sculpts = load_sculpts(snakemake.input.sculpts)
    trajectory = np.load(snakemake.input.trajectory)
    write_arkit_csv(
        snakemake.output[0], trajectory["weights"], sculpts["weights"], [str(n) for n in sculpts["weight_names"]],
        float(trajectory["fps"]), neutral_index=int(sculpts["neutral_index"]), source=snakemake.wildcards.utt,
    )
