"""Rule preview_<batch>__<character>: each USD animation + audio -> MP4 rendered headless, with sound,
beside the real video where the utterance has one."""

from lipsync.batches import read_manifest, write_manifest
from lipsync.preview import frames_at_rate, make_preview
from lipsync.render import MeshRenderer
from lipsync.runlog import logged
from lipsync.sculpts import load_sculpts, sculpts_path
from lipsync.usd_export import read_metadata, read_points

with logged(snakemake.log[0]) as log:
    opts = snakemake.params.preview
    sculpts_file = sculpts_path(snakemake.input.sculpts)
    sculpts = load_sculpts(sculpts_file)
    # frame the face (the iBUG-68 landmarks) rather than the whole head, so the mouth is large
    face = sculpts["landmarks"] if len(sculpts["landmarks"]) == 68 else None
    with MeshRenderer(sculpts["faces"], opts["width"], opts["height"]) as renderer:
        animation, alignments = read_manifest(snakemake.input.animation), read_manifest(snakemake.input.alignments)
        for utt, mp4 in zip(snakemake.params.ids, snakemake.output.previews):
            usd, wav = animation[utt]["usd"], alignments[utt]["wav"]
            points = read_points(usd)
            fps = read_metadata(usd)["fps"]
            renderer.fit(points, vertex_ids=face)
            video = snakemake.params.videos.get(utt)
            real = None if video is None else frames_at_rate(video, fps, len(points))
            make_preview(mp4, renderer, points, fps, wav, real_frames=real)
            log.info("%s: %d frames at %g fps%s", mp4, len(points), fps, f", beside {video}" if video else "")
    write_manifest(snakemake.output.manifest, snakemake.params.ids, {"preview": snakemake.output.previews})
