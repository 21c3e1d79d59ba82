"""Rule fit_weights: every clip's frames + key-shapes -> NNLS weights TSV per clip (Eq. 1)."""

from lipsync.batches import read_manifest
from lipsync.blendfit import fit_weights
from lipsync.keyshapes import load_keyshapes
from lipsync.runlog import logged

with logged(snakemake.log[0]) as log:
    keyshapes = load_keyshapes(snakemake.input.keyshapes)
    frames = {}
    for manifest in snakemake.input.frames:
        frames.update(read_manifest(manifest))
    for clip, weights in zip(snakemake.params.clips, snakemake.output.weights):
        table = fit_weights(frames[clip]["frames"], keyshapes, weights, clip=clip)
        log.info("%s: %d frames", clip, len(table))
