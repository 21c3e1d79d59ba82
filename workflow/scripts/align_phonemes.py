"""Rule align_phonemes: one clip's audio (+ transcript or alignment) -> TextGrid + frame labels."""

from pathlib import Path

import numpy as np

from lipsync.alignment import align_grid, align_transcript, frame_labels, read_textgrid, write_textgrid
from lipsync.atomic import write_text
from lipsync.audio import load_audio
from lipsync.runlog import logged

with logged(snakemake.log[0]) as log:
    clip = snakemake.wildcards.clip
    given = snakemake.input.get("alignment")
    if given and Path(given).suffix.lower() == ".align":
        alignment = align_grid(given, load_audio(snakemake.input.wav), source=clip)
    elif given:
        alignment = read_textgrid(given)
    else:
        alignment = align_transcript(load_audio(snakemake.input.wav), snakemake.params.transcript, source=clip)
    times = np.load(snakemake.input.frames)["time"]
    labels = frame_labels(alignment, times)
    write_textgrid(alignment, snakemake.output.textgrid)
    rows = ["frame\ttime\tphone"] + [f"{i}\t{t:.4f}\t{p}" for i, (t, p) in enumerate(zip(times, labels))]
    write_text(snakemake.output.labels, "\n".join(rows) + "\n")
    log.info("%d words, %d phones, %d frames", len(alignment.words), len(alignment.phones), len(times))
