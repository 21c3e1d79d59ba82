"""Rule crossmap_table: one clip of the cross-mapping NPZ -> TSV."""

from lipsync.atomic import atomic_path
from lipsync.crossmap import crossmap_table, load_crossmap
from lipsync.runlog import logged

with logged(snakemake.log[0]):
    clip = load_crossmap(snakemake.input[0])[snakemake.wildcards.clip]
    with atomic_path(snakemake.output[0]) as tmp:
        crossmap_table(clip["time"], clip).to_csv(tmp, sep="\t", index=False, float_format="%.9g", na_rep="nan")
