from nnems.pipeline.job import Job
from nnems.stages.simulation import summarise_cases_job

if __name__ == "__main__":
    summarise_cases_job(
        metrics=list(snakemake.input.metrics),
        simulation=snakemake.params.simulation,
        out=snakemake.output.summary,
        job=Job.from_snakemake(snakemake),
    )
