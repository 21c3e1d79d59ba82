"""Rule sculpt: key-shapes + character -> sculpts NPZ, sculpt sheet, sculpt request folder."""

from lipsync.batches import write_manifest
from lipsync.characters import load_character
from lipsync.drafting import character_sculpts, draft_sculpts
from lipsync.keyshapes import load_keyshapes
from lipsync.runlog import logged
from lipsync.sculpt_request import sculpt_sheet, write_sculpt_request
from lipsync.sculpts import save_sculpts

with logged(snakemake.log[0]) as log:
    keyshapes = load_keyshapes(snakemake.input.keyshapes)
    character = load_character(snakemake.params.spec, keyshapes=keyshapes)
    drafts, weights, names = draft_sculpts(character, keyshapes)
    sculpts, refined = character_sculpts(character, keyshapes, drafts=drafts)
    log.info("%s: %d sculpts, %d refined by the artist", character.name, len(sculpts), int(refined.sum()))
    sculpt_sheet(snakemake.output.sheet, keyshapes, sculpts, character.faces, vertex_ids=character.controls)
    write_sculpt_request(
        snakemake.output.request, character, keyshapes, drafts, weights=weights, names=names,
        contact_sheet_png=snakemake.input.contact_sheet, sculpt_sheet_png=snakemake.output.sheet,
    )
    save_sculpts(snakemake.output.sculpts, character, sculpts, refined, keyshapes.neutral_index_,
                 weights=weights, names=names)
    write_manifest(snakemake.output.listing, [snakemake.wildcards.character], {"sculpts": [snakemake.output.sculpts]})
