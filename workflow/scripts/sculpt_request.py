"""Rule sculpt_request: drafts + key-shapes + character -> the artist's sculpt request folder."""

import numpy as np

from lipsync.characters import load_character
from lipsync.keyshapes import load_keyshapes
from lipsync.runlog import logged
from lipsync.sculpt_request import write_sculpt_request

with logged(snakemake.log[0]) as log:
    inp = snakemake.input
    keyshapes = load_keyshapes(inp.keyshapes)
    character = load_character(snakemake.params.spec, keyshapes=keyshapes)
    with np.load(inp.drafts) as npz:
        drafts, weights, names = npz["drafts"], npz["weights"], [str(n) for n in npz["names"]]
    write_sculpt_request(
        snakemake.output.request, character, keyshapes, drafts, weights=weights if names else None, names=names,
        contact_sheet_png=inp.contact_sheet, sculpt_sheet_png=inp.sheet,
    )
    log.info("%s: %d draft sculpts in %s", character.name, len(drafts), snakemake.output.request)
