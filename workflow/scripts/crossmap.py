"""Rule crossmap: NNLS weights of every training clip + sculpts -> MeshIK weights per frame."""

import json
import time

from lipsync.atomic import write_text
from lipsync.blendfit import load_weights
from lipsync.crossmap import crossmap_clips, crossmap_summary, mouth_width, save_crossmap
from lipsync.runlog import logged
from lipsync.sculpts import load_sculpts

if __name__ == "__main__":
    with logged(snakemake.log[0]) as log:
        sculpts = load_sculpts(snakemake.input.sculpts)
        start = time.perf_counter()
        tables = [load_weights(path) for path in snakemake.input.weights]
        times = [table["time"].to_numpy(float) for table, _ in tables]
        settings = snakemake.params.settings
        results = crossmap_clips(snakemake.input.sculpts, [W for _, W in tables], threads=snakemake.threads,
                                 tol=settings["tol"], regularisation=settings["regularisation"])
        for clip, result in zip(snakemake.params.clips, results):
            log.info("%s: %d frames", clip, int(result["valid"].sum()))
        elapsed = time.perf_counter() - start
        save_crossmap(snakemake.output.weights, snakemake.params.clips, times, results)
        metrics = crossmap_summary(results, mouth_width(sculpts))
        metrics.update(clips=len(results))
        # the outputs are cached: timings would make their bytes differ on every run
        log.info("%d frames in %.1f s (%.0f frames/s, %d threads)", metrics["frames"], elapsed,
                 metrics["frames"] / elapsed, snakemake.threads)
        write_text(snakemake.output.metrics, json.dumps(metrics, indent=2) + "\n")
