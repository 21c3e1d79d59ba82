# Shared definitions: the results folder and the training clips from the sheet.

import pandas as pd

from lipsync.sheets import TrainingClip, read_training_sheet

RESULTS = config["results"]


def _training_clips():
    sheet = config["training"]["sheet"]
    if sheet == "demo":
        from lipsync.demo.sentences import training_sentences

        limit = config["demo"]["sentences"]
        return {
            clip: TrainingClip(clip=clip, video=f"{RESULTS}/demo/video/{clip}.mp4", transcript=text)
            for clip, text in training_sentences(limit)
        }
    frame = pd.read_csv(sheet, sep="\t", dtype=str, keep_default_na=False)
    validate(frame, "../schemas/train_sheet.schema.yaml")
    return {c.clip: c for c in read_training_sheet(sheet)}


TRAINING = _training_clips()
CLIPS = list(TRAINING)


def clip_video(wildcards):
    return str(TRAINING[wildcards.clip].video)


wildcard_constraints:
    clip="[A-Za-z0-9_.-]+",
