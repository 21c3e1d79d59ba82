# Shared definitions: the results folder, the training clips, code hashes.

import functools
import os

import pandas as pd

from lipsync import provenance
from lipsync.batches import batch_items, batch_name
from lipsync.sheets import TrainingClip, read_training_sheet

RESULTS = config["results"]

# A rule's code hash is a parameter, so that a library change reruns exactly the rules that use
# it: the hash of the lipsync modules its script imports, followed through the imports of those
# modules, inside functions too (lipsync.provenance). Each is computed once a run: the rules
# defined per batch ask for theirs once a batch.
SCRIPTS = os.path.join(workflow.basedir, "workflow", "scripts")


@functools.cache
def code_hash(script):
    """Code hash of the rule whose script is workflow/scripts/<script>.py."""
    return provenance.code_hash(os.path.join(SCRIPTS, f"{script}.py"))


@functools.cache
def modules_hash(*modules):
    """Code hash of a `run:` block that imports the given lipsync modules (dotted names)."""
    return provenance.code_hash(*modules)


# Inputs are named by path, never as rules.<name>.output: such a reference makes Snakemake
# pull the producing rule into every run of the consumer (even under --allowed-rules, as the
# rule-level tests use), and with thousands of inputs its bookkeeping grows quadratically.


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



def character_spec(spec):
    """A character of the config: "performer", or a character folder or YAML path, relative to
    the working directory, else (the project's own, e.g. characters/ict_facekit of the
    default config) to the project folder, so a run in another directory finds it too."""
    if spec == "performer" or os.path.isabs(spec) or os.path.exists(spec):
        return spec
    own = os.path.join(workflow.basedir, spec)
    return own if os.path.exists(own) else spec


CHARACTERS = {character_name(spec): spec for spec in map(character_spec, config["characters"])}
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
    sheet, voice = config["utterances"]["sheet"], config["utterances"]["voice"]
    if sheet == "demo":
        from lipsync.demo.sentences import NOVEL
        from lipsync.voices import check_speakable

        ids = [f"novel_{k + 1:02d}" for k in range(len(NOVEL))]
        for text in NOVEL:
            check_speakable(text, voice)
        return {i: Utterance(id=i, kind="text", text=t, voice=voice) for i, t in zip(ids, NOVEL)}
    return {u.id: u for u in read_utterance_sheet(sheet, voice=voice)}


UTTERANCES = _utterances()
UTTERANCE_BATCHES = batch_items(list(UTTERANCES), config["utterances"]["batch_size"])


