# The held-out evaluation (lipsync.evaluation): every model kind against the held-out training
# clips, beside the baselines; and the lines the workflow animated for held-out clips.

# held-out clips that are also lines of the utterance sheet (same id, e.g. GRID's example)
HELD_OUT_LINES = [u for u in UTTERANCES if u in HELD_OUT_CLIPS]


rule evaluate:
    """Per character: each model kind against the held-out clips (every N-th training clip
    in sorted order, never seen by the models), with the linear, step and closed-mouth
    baselines and the character's lip error."""
    input:
        models=[model_path("{character}", kind) for kind in MODEL_KINDS],
        crossmap=f"{RESULTS}/crossmap/{{character}}/crossmap.npz",
        sculpts=f"{RESULTS}/characters/{{character}}/sculpts.npz",
        keyshapes=f"{RESULTS}/keyshapes/keyshapes.npz",
        frames=[frames_npz(c) for c in HELD_OUT_CLIPS],
        alignments=expand(f"{RESULTS}/alignment/{{clip}}.TextGrid", clip=HELD_OUT_CLIPS),
        audio=[frames_wav(c) for c in HELD_OUT_CLIPS],
    output:
        multiext(f"{RESULTS}/evaluation/{{character}}/evaluation", json=".json", markdown=".md"),
    cache: True
    params:
        # Snakemake's cache hash leaves wildcards out: without this, characters whose inputs
        # come from one upstream job would share one cache entry
        character="{character}",
        code=code_hash("evaluate"),
        kinds=list(MODEL_KINDS),
        clips=HELD_OUT_CLIPS,
    log:
        f"{RESULTS}/logs/evaluate/{{character}}.log",
    script:
        "../scripts/evaluate.py"


rule evaluate_lines:
    """Per character: the animated lines of held-out clips (the workflow's own output: their
    alignment, the chosen model, the trajectory file) against the clips' video."""
    input:
        trajectories=[trajectory_path("{character}", u) for u in HELD_OUT_LINES],
        crossmap=f"{RESULTS}/crossmap/{{character}}/crossmap.npz",
        sculpts=f"{RESULTS}/characters/{{character}}/sculpts.npz",
        keyshapes=f"{RESULTS}/keyshapes/keyshapes.npz",
        frames=[frames_npz(c) for c in HELD_OUT_LINES],
        alignments=[utterance_textgrid(u) for u in HELD_OUT_LINES],
        audio=[utterance_wav(u) for u in HELD_OUT_LINES],
    output:
        multiext(f"{RESULTS}/evaluation/{{character}}/lines", json=".json", markdown=".md"),
    params:
        code=code_hash("evaluate_lines"),
        lines=HELD_OUT_LINES,
        kind=MODEL_KIND,
    log:
        f"{RESULTS}/logs/evaluate_lines/{{character}}.log",
    script:
        "../scripts/evaluate_lines.py"
