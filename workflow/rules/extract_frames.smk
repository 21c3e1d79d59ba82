rule extract_frames:
    """Per clip: face landmarks, head pose, canonical landmarks, mouth crops; 16 kHz audio."""
    input:
        video=clip_video,
    output:
        frames=f"{RESULTS}/frames/{{clip}}.npz",
        wav=f"{RESULTS}/audio/{{clip}}.wav",
    params:
        code=code_hash("extract_frames"),
        tracking=config["tracking"],
    log:
        f"{RESULTS}/logs/extract_frames/{{clip}}.log",
    script:
        "../scripts/extract_frames.py"
