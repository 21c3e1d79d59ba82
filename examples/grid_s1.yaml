# Worked example: the 200 GRID s1 clips in ../shared/data/grid_s1.
#   .venv/bin/python -m lipsync.sheets grid ../shared/data/grid_s1 -o grid_train.tsv
#   .venv/bin/python -m lipsync.sheets grid-utterances ../shared/data/grid_s1 -o grid_utterances.tsv
#   .venv/bin/snakemake --configfile examples/grid_s1.yaml
training:
  sheet: grid_train.tsv          # clip, video, transcript, alignment (.align word times)
tracking:
  # four source clips have 10-12 grey or garbled frames at the start (13-16 %); those
  # frames are left out (invalid), the rest of the clip is used
  max_invalid_share: 0.2
keyshapes:
  # config.yaml's value (7) is tuned for the small demo corpus; on these 15,000 frames the
  # library default gives about 20 key-shapes (63 with 7)
  preference_factor: 30
characters: [performer, characters/ict_facekit]
synthesis:
  # GRID's video rate: the held-out lines' previews then show the real clip frame for frame,
  # and the evaluation reads the animation at the clip's own frames without resampling
  fps: 25
utterances:
  sheet: grid_utterances.tsv     # the 20 held-out clips' audio and transcripts
