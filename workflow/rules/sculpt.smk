rule sculpt:
    """Per character: one sculpt per key-shape (refined by the artist, else drafted),
    the sculpt sheet, and a sculpt request folder for the artist."""
    input:
        keyshapes=rules.keyshapes.output.keyshapes,
        contact_sheet=rules.keyshapes.output.contact_sheet,
        character=character_inputs,
    output:
        sculpts=f"{RESULTS}/characters/{{character}}/sculpts.npz",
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
