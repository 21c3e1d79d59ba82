"""Rule align_utterance: one utterance -> phone TextGrid + WAV (alignment, TextGrid or TTS)."""

from lipsync.alignment import write_textgrid
from lipsync.runlog import logged
from lipsync.utterances import prepare_utterance

with logged(snakemake.log[0]) as log:
    alignment = prepare_utterance(snakemake.params.utterance, snakemake.output.wav)
    write_textgrid(alignment, snakemake.output.textgrid)
    log.info("%s: %.2f s, %d phones", snakemake.wildcards.utt, alignment.duration, len(alignment.phones))
