"""Rule extract_frames_<batch>: each training video -> frame NPZ + 16 kHz mono WAV; the batch manifest."""

from lipsync.audio import extract_audio
from lipsync.batches import write_manifest
from lipsync.runlog import logged
from lipsync.tracking import save_frames, track_video

with logged(snakemake.log[0]) as log:
    opts = snakemake.params.tracking
    clips, out = snakemake.params.clips, snakemake.output
    frames_files = [out[f"frames_{k}"] for k in range(len(clips))]
    wav_files = [out[f"wav_{k}"] for k in range(len(clips))]
    for clip, video, frames_file, wav_file in zip(clips, snakemake.input.videos, frames_files, wav_files):
        frames = track_video(
            video,
            max_gap=opts["max_gap"],
            max_invalid_share=opts["max_invalid_share"],
            crop_size=(opts["crop_height"], opts["crop_width"]),
        )
        extract_audio(video, wav_file)
        save_frames(frames_file, frames)
        log.info(
            "%s: %d frames, %d interpolated, %d invalid",
            clip, len(frames["time"]), int(frames["n_interpolated"]), int(frames["n_invalid"]),
        )
    write_manifest(out.manifest, clips, {"frames": frames_files, "wav": wav_files})
