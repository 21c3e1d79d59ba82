# Shared definitions: the results folder, the training clips, code hashes.

import pandas as pd

from lipsync.batches import batch_items, batch_name
from lipsync.provenance import source_hash
from lipsync.sheets import TrainingClip, read_training_sheet

RESULTS = config["results"]

# The lipsync modules each rule runs; their source hash is a parameter of the rule,
# so that a library change reruns exactly the rules that use it.
RULE_MODULES = {
    "demo": ("demo", "tts", "arpabet", "audio", "alignment", "atomic"),
    "extract_frames": ("video", "tracking", "landmarks", "audio", "batches", "atomic"),
    "align_phonemes": ("alignment", "arpabet", "audio", "batches", "atomic"),
    "keyshapes": ("keyshapes", "affinity", "nnls", "tracking", "features", "blendfit", "nnls", "tracking", "contact_sheet", "landmarks", "atomic"),
    "fit_weights": ("keyshapes", "affinity", "nnls", "tracking", "features", "blendfit", "nnls", "tracking", "landmarks", "batches", "atomic"),
    "sculpt": (
        "characters", "drafting", "mediapipe_mesh", "sculpt_request", "sculpts", "tracking", "meshes", "render",
        "landmarks", "keyshapes", "affinity", "nnls", "tracking", "features", "data", "batches", "atomic",
    ),
    "sculpt_request": (
        "characters", "drafting", "mediapipe_mesh", "sculpt_request", "sculpts", "tracking", "meshes", "render",
        "landmarks", "keyshapes", "affinity", "nnls", "tracking", "features", "data", "atomic",
    ),
    "crossmap": (
        "crossmap", "sculpts", "meshik", "meshes", "blendfit", "nnls", "tracking", "landmarks",
        "atomic",
    ),
    "phoneme_model": ("phonemes", "synthesis", "crossmap", "alignment", "arpabet", "data", "atomic"),
    "align_utterances": ("utterances", "alignment", "arpabet", "audio", "tts", "sheets", "batches", "atomic"),
    "animate": (
        "synthesis", "phonemes", "alignment", "arpabet", "usd_export", "meshik", "weights_export", "crossmap", "sculpts", "meshes", "batches", "atomic",
    ),
    "preview": ("render", "preview", "video", "usd_export", "sculpts", "meshes", "batches", "atomic"),
    "evaluate": (
        "evaluation", "phonemes", "synthesis", "alignment", "arpabet", "landmarks", "crossmap", "sculpts",
        "keyshapes", "affinity", "nnls", "tracking", "features", "meshik", "meshes",
        "atomic",
    ),
    "report": ("report", "alignment", "arpabet", "batches", "atomic"),
}


# Inputs are named by path, never as rules.<name>.output: such a reference makes Snakemake
# pull the producing rule into every run of the consumer (even under --allowed-rules, as the
# rule-level tests use), and with thousands of inputs its bookkeeping grows quadratically.


def code_hash(rule_name):
    return source_hash(*RULE_MODULES[rule_name])


def settings(section):
    """A config section as a parameter, keys sorted: reordering keys in a YAML reruns nothing."""
    return dict(sorted(config[section].items()))


def _demo_clips():
    from lipsync.demo.corpus import clip_id, transcript_text
    from lipsync.demo.sentences import TRAINING as sentences

    limit = config["demo"]["sentences"]
    chosen = sentences if limit is None else sentences[:limit]
    return {clip_id(i): transcript_text(s) for i, s in enumerate(chosen)}


def _training_clips():
    sheet = config["training"]["sheet"]
    if sheet == "demo":
        # the demo's alignments are espeak-ng's own phone timings, exact by construction
        return {
            clip: TrainingClip(
                clip=clip, video=f"{RESULTS}/demo/video/{clip}.mp4", transcript=text,
                alignment=f"{RESULTS}/demo/alignments/{clip}.TextGrid",
            )
            for clip, text in DEMO_TRANSCRIPTS.items()
        }
    # lipsync's checks first: their messages name the sheet, the line and the file
    clips = {c.clip: c for c in read_training_sheet(sheet)}
    validate(pd.read_csv(sheet, sep="\t", dtype=str, keep_default_na=False), "../schemas/train_sheet.schema.yaml")
    return clips


DEMO_TRANSCRIPTS = _demo_clips()
DEMO_CLIPS = list(DEMO_TRANSCRIPTS)
TRAINING = _training_clips()
CLIPS = list(TRAINING)


# Per-clip work (tracking, alignment) runs in content-defined batches of clips, as the
# utterances do (see utterances.smk and lipsync.batches).
CLIP_BATCHES = batch_items(CLIPS, config["training"]["batch_size"])


def frames_npz(clip):
    return f"{RESULTS}/frames/{clip}.npz"


def frames_wav(clip):
    return f"{RESULTS}/frames/{clip}.wav"


def frames_manifest(batch):
    return f"{RESULTS}/manifests/frames/{batch}.tsv"


# ---------------------------------------------------------------- characters
from lipsync.characters import character_drafting, character_files, character_name

CHARACTERS = {character_name(spec): spec for spec in config["characters"]}
ARKIT_CHARACTERS = [name for name, spec in CHARACTERS.items() if character_drafting(spec) == "arkit"]


def sculpts_manifest(character):
    return f"{RESULTS}/manifests/sculpts/{character}.tsv"


def character_inputs(wildcards):
    return [str(p) for p in character_files(CHARACTERS[wildcards.character])]


wildcard_constraints:
    character="[A-Za-z0-9_.-]+",


# ---------------------------------------------------------------- utterances
from lipsync.sheets import Utterance, read_utterance_sheet, reference_videos


def _utterances():
    sheet = config["utterances"]["sheet"]
    if sheet == "demo":
        from lipsync.demo.sentences import NOVEL

        ids = [f"novel_{k + 1:02d}" for k in range(len(NOVEL))]
        return {i: Utterance(id=i, kind="text", text=t) for i, t in zip(ids, NOVEL)}
    return {u.id: u for u in read_utterance_sheet(sheet)}


UTTERANCES = _utterances()
UTTERANCE_BATCHES = batch_items(list(UTTERANCES), config["utterances"]["batch_size"])


