rule sculpt:
    """Per character: one sculpt per key-shape (refined by the artist, else drafted),
    the sculpt sheet, and a sculpt request folder for the artist."""
    input:
        keyshapes=f"{RESULTS}/keyshapes/keyshapes.npz",
        contact_sheet=f"{RESULTS}/keyshapes/keyshapes.contact_sheet.png",
        character=character_inputs,
    output:
        sculpts=f"{RESULTS}/characters/{{character}}/sculpts.npz",
        # the batch rules read the sculpts through this one-line manifest: Snakemake records
        # the checksum of a job's every input once for each of its outputs (11 MB x 100s)
        listing=sculpts_manifest("{character}"),
        sheet=f"{RESULTS}/characters/{{character}}/sculpt_sheet.png",
        request=directory(f"{RESULTS}/characters/{{character}}/sculpt_request"),
    params:
        code=code_hash("sculpt"),
        spec=lambda wc: CHARACTERS[wc.character],
    benchmark:
        f"{RESULTS}/benchmarks/sculpt/{{character}}.tsv"
    log:
        f"{RESULTS}/logs/sculpt/{{character}}.log",
    script:
        "../scripts/sculpt.py"
