"""Rule align_phonemes_<batch>: each clip's audio (+ transcript or alignment) -> TextGrid + frame labels."""

from pathlib import Path

import numpy as np

from lipsync.alignment import align_grid, align_transcript, frame_labels, read_textgrid, write_textgrid
from lipsync.atomic import write_text
from lipsync.audio import load_audio
from lipsync.batches import read_manifest
from lipsync.runlog import logged

with logged(snakemake.log[0]) as log:
    params, out = snakemake.params, snakemake.output
    frames = read_manifest(snakemake.input.frames)
    for k, (clip, transcript, given) in enumerate(zip(params.clips, params.transcripts, params.alignments)):
        wav = frames[clip]["wav"]
        if given and Path(given).suffix.lower() == ".align":
            alignment = align_grid(given, load_audio(wav), source=clip)
        elif given:
            alignment = read_textgrid(given)
        else:
            alignment = align_transcript(load_audio(wav), transcript, source=clip)
        times = np.load(frames[clip]["frames"])["time"]
        labels = frame_labels(alignment, times)
        write_textgrid(alignment, out[f"textgrid_{k}"])
        rows = ["frame\ttime\tphone"] + [f"{i}\t{t:.4f}\t{p}" for i, (t, p) in enumerate(zip(times, labels))]
        write_text(out[f"labels_{k}"], "\n".join(rows) + "\n")
        log.info("%s: %d words, %d phones, %d frames", clip, len(alignment.words), len(alignment.phones), len(times))
