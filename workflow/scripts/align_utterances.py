"""Rule align_utterances_<batch>: each utterance -> phone TextGrid + WAV (alignment, TextGrid or TTS)."""

from lipsync.alignment import write_textgrid
from lipsync.batches import read_manifest, write_manifest
from lipsync.runlog import logged
from lipsync.utterances import prepare_utterance

with logged(snakemake.log[0]) as log:
    if snakemake.input.sources:
        read_manifest(snakemake.input.sources)  # the sources are still what Snakemake recorded
    outputs = zip(snakemake.params.utterances, snakemake.output.textgrids, snakemake.output.wavs)
    for utterance, textgrid, wav in outputs:
        alignment = prepare_utterance(utterance, wav)
        write_textgrid(alignment, textgrid)
        log.info("%s: %.2f s, %d phones", utterance.id, alignment.duration, len(alignment.phones))
    ids = [u.id for u in snakemake.params.utterances]
    write_manifest(snakemake.output.manifest, ids,
                   {"textgrid": snakemake.output.textgrids, "wav": snakemake.output.wavs})
