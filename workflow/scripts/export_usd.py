"""Rule export_usd: trajectory + sculpts -> animated USD mesh with the audio."""

import numpy as np

from lipsync import __version__
from lipsync.characters import load_sculpts
from lipsync.crossmap import build_meshik
from lipsync.provenance import file_hash
from lipsync.runlog import logged
from lipsync.usd_export import write_animated_mesh
from lipsync.weights_export import sculpt_names

with logged(snakemake.log[0]) as log:
    opts = snakemake.params.export
    sculpts = load_sculpts(snakemake.input.sculpts)
    trajectory = np.load(snakemake.input.trajectory)
    weights, fps = trajectory["weights"], float(trajectory["fps"])
    names = sculpt_names(len(sculpts["sculpts"]))
    points = build_meshik(sculpts).blend(weights)
    blendshapes = dict(zip(names, sculpts["sculpts"])) if opts["blendshapes"] else None
    write_animated_mesh(
        snakemake.output[0], points, sculpts["face_vertex_counts"], sculpts["face_vertex_indices"], fps,
        rest_points=sculpts["rest"], blendshapes=blendshapes, weights=weights if blendshapes else None,
        audio_path=snakemake.input.wav, meters_per_unit=float(sculpts["meters_per_unit"]),
        custom_data={
            "utterance": snakemake.wildcards.utt, "text": snakemake.params.text,
            "character": str(sculpts["name"]), "characterHash": file_hash(snakemake.input.sculpts),
            "modelHash": file_hash(snakemake.input.model), "toolVersion": __version__,
        },
    )
    log.info("%d frames, %d points", len(points), points.shape[1])
