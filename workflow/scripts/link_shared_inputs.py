from nnems.outputs import link_or_copy
from nnems.stages.job import configure_logging

if __name__ == "__main__":
    configure_logging(snakemake.log[0])
    for name in ("pv_fit", "profiles", "network"):
        link_or_copy(snakemake.input[name], snakemake.output[name])
