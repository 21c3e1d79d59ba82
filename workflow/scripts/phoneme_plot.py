"""Rule phoneme_plot: the seed model's per-phoneme means as a picture."""

from lipsync.models import load_model
from lipsync.runlog import logged

with logged(snakemake.log[0]):
    load_model(snakemake.input[0]).phoneme_model_.plot_means(snakemake.output[0])
