# Every output of the batch rules below is named, one name per file: the between-workflow
# cache stores rules with several outputs only when each is named (or all are one multiext).

for _batch, _clips in CLIP_BATCHES.items():

    rule:
        """A batch of clips: face landmarks, head pose, canonical landmarks, mouth crops
        (frame NPZ) and 16 kHz audio of each, and the batch manifest."""
        name:
            f"extract_frames_{_batch}"
        input:
            videos=[str(TRAINING[c].video) for c in _clips],
        output:
            manifest=frames_manifest(_batch),
            **{f"frames_{k}": frames_npz(c) for k, c in enumerate(_clips)},
            **{f"wav_{k}": frames_wav(c) for k, c in enumerate(_clips)},
        cache: True
        params:
            clips=_clips,
            code=code_hash("extract_frames"),
            tracking=settings("tracking"),
        resources:
            # per-batch rules have per-batch names, so the cluster profile cannot name them
            mem_mb=3000,
            runtime=20,
        log:
            f"{RESULTS}/logs/extract_frames/{_batch}.log",
        script:
            "../scripts/extract_frames.py"
