"""Rule sculpt: key-shapes + character -> sculpts NPZ (and its manifest), drafts NPZ, sculpt sheet."""

import numpy as np

from lipsync.atomic import save_npz
from lipsync.batches import write_manifest
from lipsync.characters import load_character
from lipsync.drafting import character_sculpts, draft_sculpts
from lipsync.keyshapes import load_keyshapes
from lipsync.runlog import logged
from lipsync.sculpt_request import sculpt_sheet
from lipsync.sculpts import save_sculpts

with logged(snakemake.log[0]) as log:
    out = snakemake.output
    keyshapes = load_keyshapes(snakemake.input.keyshapes)
    character = load_character(snakemake.params.spec, keyshapes=keyshapes)
    drafts, weights, names = draft_sculpts(character, keyshapes)
    sculpts, refined = character_sculpts(character, keyshapes, drafts=drafts)
    log.info("%s: %d sculpts, %d refined by the artist", character.name, len(sculpts), int(refined.sum()))
    sculpt_sheet(out.sheet, keyshapes, sculpts, character.faces, vertex_ids=character.controls)
    save_npz(out.drafts, drafts=drafts, weights=np.zeros((len(drafts), 0)) if weights is None else weights,
             names=np.asarray(names, dtype=str))
    save_sculpts(out.sculpts, character, sculpts, refined, keyshapes.neutral_index_, weights=weights, names=names)
    write_manifest(out.listing, [snakemake.wildcards.character], {"sculpts": [out.sculpts]})
