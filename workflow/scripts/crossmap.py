"""Rule crossmap: NNLS weights of every training clip + sculpts -> MeshIK weights per frame."""

import json
import time

from lipsync.atomic import atomic_path, write_text
from lipsync.blendfit import load_weights
from lipsync.characters import load_sculpts
from lipsync.crossmap import build_meshik, crossmap_summary, crossmap_table, crossmap_weights, mouth_width
from lipsync.runlog import logged

with logged(snakemake.log[0]) as log:
    sculpts = load_sculpts(snakemake.input.sculpts)
    start = time.perf_counter()
    ik = build_meshik(sculpts)
    setup = time.perf_counter() - start
    results = []
    for clip, weights_path, out in zip(snakemake.params.clips, snakemake.input.weights, snakemake.output.tables):
        table, W = load_weights(weights_path)
        result = crossmap_weights(ik, sculpts, W)
        results.append(result)
        with atomic_path(out) as tmp:
            crossmap_table(table["time"], result).to_csv(tmp, sep="\t", index=False, float_format="%.9g", na_rep="nan")
        log.info("%s: %d frames", clip, int(result["valid"].sum()))
    elapsed = time.perf_counter() - start
    metrics = crossmap_summary(results, mouth_width(sculpts))
    metrics.update(setup_s=setup, wall_s=elapsed, frames_per_s=metrics["frames"] / elapsed, clips=len(results))
    write_text(snakemake.output.metrics, json.dumps(metrics, indent=2) + "\n")
