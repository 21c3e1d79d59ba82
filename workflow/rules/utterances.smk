def _utterance_inputs(wildcards):
    utt = UTTERANCES[wildcards.utt]
    return [str(p) for p in (utt.audio, utt.textgrid) if p is not None]


rule align_utterance:
    """Per utterance: phone timings and the audio (forced alignment, TextGrid, or TTS)."""
    input:
        _utterance_inputs,
    output:
        textgrid=f"{RESULTS}/utterances/{{utt}}.TextGrid",
        wav=f"{RESULTS}/utterances/{{utt}}.wav",
    params:
        code=code_hash("align_utterance"),
        utterance=lambda wc: UTTERANCES[wc.utt],
    log:
        f"{RESULTS}/logs/align_utterance/{{utt}}.log",
    script:
        "../scripts/align_utterance.py"


rule synthesize:
    """Per utterance and character: the weight trajectory (Eq. 2)."""
    input:
        textgrid=rules.align_utterance.output.textgrid,
        model=rules.phoneme_model.output.model,
        smoothing=rules.choose_lambda.output[0],
    output:
        f"{RESULTS}/trajectories/{{character}}/{{utt}}.npz",
    params:
        code=code_hash("synthesize"),
        synthesis=settings("synthesis"),
    log:
        f"{RESULTS}/logs/synthesize/{{character}}/{{utt}}.log",
    script:
        "../scripts/synthesize.py"
