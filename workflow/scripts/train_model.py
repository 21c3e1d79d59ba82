"""Rule train_model: training clips (phones, audio, cross-mapped weights) -> one fitted mouth model."""

from lipsync.crossmap import load_crossmap
from lipsync.keyshapes import load_keyshapes
from lipsync.models import describe, fit_model, save_model
from lipsync.runlog import logged
from lipsync.training import training_data

with logged(snakemake.log[0]) as log:
    inp, par = snakemake.input, snakemake.params
    lines, targets = training_data(par.clips, load_crossmap(inp.crossmap), dict(zip(par.clips, inp.alignments)),
                                   dict(zip(par.clips, inp.audio)))
    model = fit_model(par.kind, lines, targets, load_keyshapes(inp.keyshapes), **par.settings)
    save_model(snakemake.output[0], model)
    log.info("%s model of %s fitted on %d clips; learned %s", par.kind, par.character, len(lines),
             describe(model)["learned"])
