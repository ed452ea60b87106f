from nnems.pipeline.job import configure_logging
from nnems.pipeline.outputs import copy_shared_input

if __name__ == "__main__":
    configure_logging(snakemake.log[0])
    for name in ("pv_fit", "profiles", "network"):
        copy_shared_input(snakemake.input[name], snakemake.output[name])
