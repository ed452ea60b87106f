from nnems.pipeline.job import Job
from nnems.stages.simulation import simulate_month

if __name__ == "__main__":
    simulate_month(
        controller=snakemake.wildcards.controller,
        start=snakemake.wildcards.get("start"),
        profiles=snakemake.input.profiles,
        month=snakemake.params.month,
        controllers=snakemake.params.controllers,
        model=snakemake.params.model,
        network=snakemake.input.network,
        model_file=snakemake.input.get("model"),
        out=snakemake.output.frame,
        job=Job.from_snakemake(snakemake),
    )
