"""Rule keyshapes: all training frames -> key-shapes NPZ, contact sheet PNG, metrics JSON."""

import json

from lipsync.atomic import write_text
from lipsync.blendfit import keyshape_metrics
from lipsync.contact_sheet import contact_sheet
from lipsync.keyshapes import identify_keyshapes, save_keyshapes
from lipsync.runlog import logged

with logged(snakemake.log[0]) as log:
    settings = {k: v for k, v in snakemake.params.settings.items() if v is not None}
    frames = dict(zip(snakemake.params.clips, snakemake.input.frames))
    keyshapes = identify_keyshapes(frames, n_jobs=snakemake.threads, **settings)
    log.info("K = %d key-shapes from %d frames", keyshapes.n_keyshapes_, len(keyshapes.train_features_))
    save_keyshapes(snakemake.output.keyshapes, keyshapes)
    contact_sheet(keyshapes, snakemake.output.contact_sheet)
    metrics = keyshape_metrics(keyshapes)
    metrics["ap"] = keyshapes.stats_
    write_text(snakemake.output.metrics, json.dumps(metrics, indent=2, default=float) + "\n")
