"""Rule extract_frames: one training video -> frame NPZ + 16 kHz mono WAV."""

from lipsync.audio import extract_audio
from lipsync.runlog import logged
from lipsync.tracking import save_frames, track_video

with logged(snakemake.log[0]) as log:
    opts = snakemake.params.tracking
    frames = track_video(
        snakemake.input.video,
        max_gap=opts["max_gap"],
        max_invalid_share=opts["max_invalid_share"],
        crop_size=(opts["crop_height"], opts["crop_width"]),
    )
    extract_audio(snakemake.input.video, snakemake.output.wav)
    save_frames(snakemake.output.frames, frames)
    log.info(
        "%d frames, %d interpolated, %d invalid",
        len(frames["time"]), int(frames["n_interpolated"]), int(frames["n_invalid"]),
    )
