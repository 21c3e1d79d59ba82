def _alignment_input(wildcards):
    clip = TRAINING[wildcards.clip]
    inputs = {
        "wav": f"{RESULTS}/frames/{wildcards.clip}.wav",
        "frames": f"{RESULTS}/frames/{wildcards.clip}.npz",
    }
    if clip.alignment is not None:
        inputs["alignment"] = str(clip.alignment)
    return inputs


rule align_phonemes:
    """Per clip: words and phones (TextGrid) and the phone at every video frame."""
    input:
        unpack(_alignment_input),
    output:
        textgrid=f"{RESULTS}/alignment/{{clip}}.TextGrid",
        labels=f"{RESULTS}/alignment/{{clip}}.labels.tsv",
    cache: True
    params:
        # Snakemake's cache hash leaves wildcards out (see extract_frames)
        clip="{clip}",
        code=code_hash("align_phonemes"),
        transcript=lambda wc: TRAINING[wc.clip].transcript,
    log:
        f"{RESULTS}/logs/align_phonemes/{{clip}}.log",
    script:
        "../scripts/align_phonemes.py"
