"""Rule crossmap: NNLS weights of every training clip + sculpts -> MeshIK weights per frame."""

import json
import time

from lipsync.atomic import write_text
from lipsync.blendfit import load_weights
from lipsync.sculpts import load_sculpts
from lipsync.crossmap import build_meshik, crossmap_summary, crossmap_weights, mouth_width, save_crossmap
from lipsync.runlog import logged

with logged(snakemake.log[0]) as log:
    sculpts = load_sculpts(snakemake.input.sculpts)
    start = time.perf_counter()
    ik = build_meshik(sculpts)
    setup = time.perf_counter() - start
    times, results = [], []
    for clip, weights_path in zip(snakemake.params.clips, snakemake.input.weights):
        table, W = load_weights(weights_path)
        results.append(crossmap_weights(ik, sculpts, W))
        times.append(table["time"].to_numpy(float))
        log.info("%s: %d frames", clip, int(results[-1]["valid"].sum()))
    elapsed = time.perf_counter() - start
    save_crossmap(snakemake.output.weights, snakemake.params.clips, times, results)
    metrics = crossmap_summary(results, mouth_width(sculpts))
    metrics.update(setup_s=setup, wall_s=elapsed, frames_per_s=metrics["frames"] / elapsed, clips=len(results))
    write_text(snakemake.output.metrics, json.dumps(metrics, indent=2) + "\n")
