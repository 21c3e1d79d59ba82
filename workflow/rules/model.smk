# The mouth models (lipsync.models): all kinds are fitted for every character on the
# training clips that the evaluation does not hold out; `model.kind` animates the lines.

from lipsync.models import KINDS as MODEL_KINDS
from lipsync.training import split_clips

TRAIN_CLIPS, HELD_OUT_CLIPS = split_clips(CLIPS, config["evaluation"]["hold_out_every"])
MODEL_KIND = config["model"]["kind"]
# text lines are read from their TTS audio only where the training voice is the TTS voice too
TTS_AUDIO = config["model"]["tts_audio"]
if TTS_AUDIO == "auto":
    TTS_AUDIO = config["training"]["sheet"] == "demo"


wildcard_constraints:
    kind="|".join(MODEL_KINDS),


def model_path(character, kind):
    return f"{RESULTS}/model/{character}/{kind}.npz"


rule train_model:
    """Per character and model kind: fit on the training clips' cross-mapped weights, their
    phone alignments and audio (hyperparameters cross-validated over those clips; the
    sequence model's loss reads the key-shapes' lips)."""
    input:
        crossmap=f"{RESULTS}/crossmap/{{character}}/crossmap.npz",
        keyshapes=f"{RESULTS}/keyshapes/keyshapes.npz",
        alignments=expand(f"{RESULTS}/alignment/{{clip}}.TextGrid", clip=TRAIN_CLIPS),
        audio=[frames_wav(c) for c in TRAIN_CLIPS],
    output:
        model_path("{character}", "{kind}"),
    cache: True
    params:
        # Snakemake's cache hash leaves wildcards out: without this, every character whose inputs
        # come from one upstream job (e.g. the demo corpus) would share one cache entry
        character="{character}",
        kind="{kind}",
        clips=TRAIN_CLIPS,
        code=code_hash("train_model"),
        settings=lambda wildcards: dict(sorted(config["model"].get(wildcards.kind, {}).items())),
    log:
        f"{RESULTS}/logs/train_model/{{character}}.{{kind}}.log",
    script:
        "../scripts/train_model.py"


rule phoneme_plot:
    """Per character: a picture of the seed model's per-phoneme mean weights."""
    input:
        model_path("{character}", "ezzat"),
    output:
        f"{RESULTS}/model/{{character}}/phonemes.png",
    params:
        code=code_hash("phoneme_plot"),
    log:
        f"{RESULTS}/logs/phoneme_plot/{{character}}.log",
    script:
        "../scripts/phoneme_plot.py"
