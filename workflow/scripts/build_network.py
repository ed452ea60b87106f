from nnems.pipeline.job import Job
from nnems.stages.inputs import build_network

if __name__ == "__main__":
    build_network(
        model=snakemake.params.model,
        out=snakemake.output.network,
        job=Job.from_snakemake(snakemake),
    )
