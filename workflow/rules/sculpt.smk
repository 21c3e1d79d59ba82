rule sculpt:
    """Per character: one sculpt per key-shape (refined by the artist, else drafted), the
    drafts, and the sculpt sheet. Cached: the artist's files live in the sculpt request
    folder (sculpt_request, not cached), never in these outputs."""
    input:
        keyshapes=f"{RESULTS}/keyshapes/keyshapes.npz",
        character=character_inputs,
    output:
        sculpts=f"{RESULTS}/characters/{{character}}/sculpts.npz",
        # the batch rules read the sculpts through this one-line manifest: Snakemake records
        # the checksum of a job's every input once for each of its outputs (11 MB x 100s)
        listing=sculpts_manifest("{character}"),
        drafts=f"{RESULTS}/characters/{{character}}/drafts.npz",
        sheet=f"{RESULTS}/characters/{{character}}/sculpt_sheet.png",
    cache: True
    params:
        # Snakemake's cache hash leaves wildcards out
        character="{character}",
        code=code_hash("sculpt"),
        spec=lambda wc: CHARACTERS[wc.character],
    log:
        f"{RESULTS}/logs/sculpt/{{character}}.log",
    script:
        "../scripts/sculpt.py"


rule sculpt_request:
    """Per character: the sculpt request folder for the artist (contact sheet, draft sculpts
    as OBJ, their weights, how to refine them)."""
    input:
        keyshapes=f"{RESULTS}/keyshapes/keyshapes.npz",
        contact_sheet=f"{RESULTS}/keyshapes/keyshapes.contact_sheet.png",
        drafts=f"{RESULTS}/characters/{{character}}/drafts.npz",
        sheet=f"{RESULTS}/characters/{{character}}/sculpt_sheet.png",
        character=character_inputs,
    output:
        request=directory(f"{RESULTS}/characters/{{character}}/sculpt_request"),
    params:
        code=code_hash("sculpt_request"),
        spec=lambda wc: CHARACTERS[wc.character],
    benchmark:
        f"{RESULTS}/benchmarks/sculpt_request/{{character}}.tsv"
    log:
        f"{RESULTS}/logs/sculpt_request/{{character}}.log",
    script:
        "../scripts/sculpt_request.py"
