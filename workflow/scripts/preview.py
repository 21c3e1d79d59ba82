"""Rule preview: USD animation + audio -> MP4 rendered headless, with sound."""

from lipsync.characters import load_sculpts
from lipsync.preview import make_preview
from lipsync.render import MeshRenderer
from lipsync.runlog import logged
from lipsync.usd_export import read_metadata, read_points

with logged(snakemake.log[0]) as log:
    opts = snakemake.params.preview
    sculpts = load_sculpts(snakemake.input.sculpts)
    points = read_points(snakemake.input.usd)
    fps = read_metadata(snakemake.input.usd)["fps"]
    # frame the face (the iBUG-68 landmarks) rather than the whole head, so the mouth is large
    face = sculpts["landmarks"] if len(sculpts["landmarks"]) == 68 else None
    with MeshRenderer(sculpts["faces"], opts["width"], opts["height"]) as renderer:
        renderer.fit(points, vertex_ids=face)
        make_preview(snakemake.output[0], renderer, points, fps, snakemake.input.wav)
    log.info("%d frames at %g fps", len(points), fps)
