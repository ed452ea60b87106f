from nnems.pipeline.job import configure_logging
from nnems.pipeline.outputs import link_or_copy

if __name__ == "__main__":
    configure_logging(snakemake.log[0])
    for name in ("pv_fit", "profiles", "network"):
        link_or_copy(snakemake.input[name], snakemake.output[name])
