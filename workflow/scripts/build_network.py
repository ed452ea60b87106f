from nnems.pipeline.job import Job
from nnems.stages.microgrid import build_network_job

if __name__ == "__main__":
    build_network_job(
        model=snakemake.params.model,
        out=snakemake.output.network,
        job=Job.from_snakemake(snakemake),
    )
