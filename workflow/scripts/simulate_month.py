from nnems.pipeline.job import Job
from nnems.stages.simulation import simulate_month_job

if __name__ == "__main__":
    simulate_month_job(
        controller=snakemake.wildcards.controller,
        profiles=snakemake.input.profiles,
        simulation=snakemake.params.simulation,
        model=snakemake.params.model,
        network=snakemake.input.network,
        model_file=snakemake.input.get("model"),
        out=snakemake.output.frame,
        job=Job.from_snakemake(snakemake),
    )
