"""Rule keyshapes: all training frames -> key-shapes NPZ, contact sheet PNG, metrics JSON."""

from lipsync.keyshapes import build_keyshapes
from lipsync.runlog import logged

with logged(snakemake.log[0]) as log:
    keyshapes = build_keyshapes(
        dict(zip(snakemake.params.clips, snakemake.input.frames)),
        snakemake.output.keyshapes, snakemake.output.contact_sheet, snakemake.output.metrics,
        n_jobs=snakemake.threads, **snakemake.params.settings,
    )
    log.info("K = %d key-shapes, AP stats: %s", keyshapes.n_keyshapes_, keyshapes.stats_)
