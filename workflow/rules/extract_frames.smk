rule extract_frames:
    """Per clip: face landmarks, head pose, canonical landmarks, mouth crops; 16 kHz audio."""
    input:
        video=clip_video,
    output:
        multiext(f"{RESULTS}/frames/{{clip}}", frames=".npz", wav=".wav"),
    cache: True
    params:
        # Snakemake's cache hash leaves wildcards out: without this, every clip whose inputs
        # come from one upstream job (e.g. the demo corpus) would share one cache entry
        clip="{clip}",
        code=code_hash("extract_frames"),
        tracking=settings("tracking"),
    log:
        f"{RESULTS}/logs/extract_frames/{{clip}}.log",
    script:
        "../scripts/extract_frames.py"
