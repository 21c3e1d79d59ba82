"""Rule demo_corpus: generate the embedded demo corpus (deterministic)."""

from pathlib import Path

from lipsync.demo.corpus import generate_corpus
from lipsync.runlog import logged

with logged(snakemake.log[0]) as log:
    out_dir = Path(snakemake.output.train).parent
    result = generate_corpus(
        out_dir,
        n_sentences=snakemake.params.n_sentences,
        progress=lambda clip, n: log.info("%s: %d frames", clip, n),
    )
    log.info("%d clips, %d frames, %.1f s", len(result["clips"]), result["n_frames"], result["duration_s"])
