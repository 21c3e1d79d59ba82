"""Rule animate_<batch>__<character>: for each utterance of the batch, phone timings and audio +
mouth model -> weight trajectory -> animated USD mesh with the audio, and the weight exports."""

import time

from threadpoolctl import threadpool_limits

from lipsync import __version__
from lipsync.batches import read_manifest, write_manifest
from lipsync.sculpts import load_sculpts, sculpts_path
from lipsync.crossmap import build_meshik
from lipsync.models import load_line, load_model
from lipsync.provenance import file_hash
from lipsync.runlog import logged
from lipsync.trajectories import write_trajectory
from lipsync.usd_export import write_animated_mesh
from lipsync.weights_export import (sculpt_names, write_arkit_csv, write_live_link_face_csv, write_weights_csv,
                                    write_weights_json)

# the per-line products are small: BLAS threads beyond the job's own only contend with the other jobs
threadpool_limits(snakemake.threads, user_api="blas")

with logged(snakemake.log[0]) as log:
    inp, out, params = snakemake.input, snakemake.output, snakemake.params
    opts, export = params.synthesis, params.export
    alignments = read_manifest(inp.alignments)
    model = load_model(inp.model)
    fps = float(opts["fps"])
    sculpts_file = sculpts_path(inp.sculpts)
    sculpts = load_sculpts(sculpts_file)
    ik = build_meshik(sculpts)  # factored once for the whole batch
    names = sculpt_names(len(sculpts["sculpts"]))
    blendshapes = dict(zip(names, sculpts["sculpts"])) if export["blendshapes"] else None
    hashes = {"characterHash": file_hash(sculpts_file), "modelHash": file_hash(inp.model)}
    if "arkit_gltf" in out.keys():  # the ARKit .glb's morph targets are the rig's blendshapes
        from lipsync.characters import load_character
        from lipsync.drafting import load_rig

        rig = load_rig(load_character(params.character))
    for k, utt in enumerate(params.ids):
        # text lines are spoken by the TTS voice: its audio is used only where model.tts_audio says so
        use_audio = params.line_kinds[k] != "text" or params.tts_audio
        line = load_line(utt, alignments[utt]["textgrid"], alignments[utt]["wav"] if use_audio else None)
        weights = model.predict_frames(line, fps)
        write_trajectory(out.trajectories[k], weights, fps, line.duration, model.kind)
        start = time.perf_counter()
        points = ik.blend(weights)
        blended = time.perf_counter()
        write_animated_mesh(
            out.usd[k], points, sculpts["face_vertex_counts"], sculpts["face_vertex_indices"], fps,
            rest_points=sculpts["rest"], blendshapes=blendshapes, weights=weights if blendshapes else None,
            audio_path=alignments[utt]["wav"], meters_per_unit=float(sculpts["meters_per_unit"]),
            custom_data={"utterance": utt, "text": params.texts[k], "character": str(sculpts["name"]),
                         "toolVersion": __version__, **hashes},
        )
        written = time.perf_counter()
        if "weights_csv" in out.keys():
            write_weights_csv(out.weights_csv[k], weights, names, fps)
            write_weights_json(out.weights_json[k], weights, names, fps)
        if "arkit_csv" in out.keys():
            arkit = write_arkit_csv(
                out.arkit_csv[k], weights, sculpts["weights"], [str(n) for n in sculpts["weight_names"]], fps,
                neutral_index=int(sculpts["neutral_index"]), source=utt,
            )
            write_live_link_face_csv(out.live_link_csv[k], arkit, [str(n) for n in sculpts["weight_names"]], fps,
                                     source=utt)
        if "gltf" in out.keys():
            from lipsync.gltf_export import write_arkit_glb, write_sculpts_glb
            from lipsync.player import write_glb_script

            meta = {"utterance": utt, "text": params.texts[k], "character": str(sculpts["name"]), **hashes}
            write_glb_script(write_sculpts_glb(out.gltf[k], sculpts, weights, fps, audio_path=alignments[utt]["wav"],
                                               custom_data=meta))
            if "arkit_gltf" in out.keys():
                write_arkit_glb(out.arkit_gltf[k], sculpts, rig, weights, fps, audio_path=alignments[utt]["wav"],
                                audio_name=f"{utt}.wav", custom_data=meta)
        log.info("%s: %d frames at %g fps (%s model, %s), %d points; blend %.1f ms, USD write %.1f ms a frame",
                 utt, len(weights), fps, model.kind, "with audio" if line.audio is not None else "phones only",
                 points.shape[1], 1e3 * (blended - start) / len(weights),
                 1e3 * (written - blended) / len(weights))
    write_manifest(out.manifest, params.ids, {"usd": out.usd, "trajectory": out.trajectories,
                                              **({"gltf": out.gltf, "gltf_script": out.gltf_script}
                                                 if "gltf" in out.keys() else {})})
