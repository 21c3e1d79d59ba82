"""Rule fit_weights: one clip's frames + key-shapes -> NNLS weights TSV (Eq. 1)."""

from lipsync.blendfit import fit_weights
from lipsync.runlog import logged

with logged(snakemake.log[0]):
    fit_weights(snakemake.input.frames, snakemake.input.keyshapes, snakemake.output.weights)
