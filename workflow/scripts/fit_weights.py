"""Rule fit_weights: one clip's frames + key-shapes -> NNLS weights TSV (Eq. 1)."""

from lipsync.blendfit import fit_clip, save_weights
from lipsync.keyshapes import load_keyshapes
from lipsync.runlog import logged

with logged(snakemake.log[0]) as log:
    keyshapes = load_keyshapes(snakemake.input.keyshapes)
    table = fit_clip(snakemake.input.frames, keyshapes, clip=snakemake.wildcards.clip)
    save_weights(snakemake.output.weights, table)
    log.info("%d frames, median relative error %.4f", len(table), table["relative_error"].median())
