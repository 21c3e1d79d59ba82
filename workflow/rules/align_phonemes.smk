def alignment_textgrid(clip):
    return f"{RESULTS}/alignment/{clip}.TextGrid"


def alignment_labels(clip):
    return f"{RESULTS}/alignment/{clip}.labels.tsv"


for _batch, _clips in CLIP_BATCHES.items():

    rule:
        """A batch of clips: words and phones (TextGrid) and the phone at every video frame
        of each (forced alignment of the transcript, or the given alignment)."""
        name:
            f"align_phonemes_{_batch}"
        input:
            frames=frames_manifest(_batch),
            alignments=[str(TRAINING[c].alignment) for c in _clips if TRAINING[c].alignment is not None],
        output:
            **{f"textgrid_{k}": alignment_textgrid(c) for k, c in enumerate(_clips)},
            **{f"labels_{k}": alignment_labels(c) for k, c in enumerate(_clips)},
        cache: True
        params:
            clips=_clips,
            code=code_hash("align_phonemes"),
            transcripts=[TRAINING[c].transcript for c in _clips],
            alignments=[None if TRAINING[c].alignment is None else str(TRAINING[c].alignment) for c in _clips],
        log:
            f"{RESULTS}/logs/align_phonemes/{_batch}.log",
        script:
            "../scripts/align_phonemes.py"
