"""Rule crossmap_table: the cross-mapping NPZ -> one TSV per clip."""

from lipsync.atomic import atomic_path
from lipsync.crossmap import crossmap_table, load_crossmap
from lipsync.runlog import logged

with logged(snakemake.log[0]):
    clips = load_crossmap(snakemake.input[0])
    for clip, path in zip(snakemake.params.clips, snakemake.output):
        with atomic_path(path) as tmp:
            crossmap_table(clips[clip]["time"], clips[clip]).to_csv(
                tmp, sep="\t", index=False, float_format="%.9g", na_rep="nan"
            )
