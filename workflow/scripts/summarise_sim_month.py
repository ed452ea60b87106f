from nnems.pipeline.job import Job
from nnems.stages.simulation import summarise_month_job

if __name__ == "__main__":
    summarise_month_job(
        frames=list(snakemake.input.frames),
        simulation=snakemake.params.simulation,
        model=snakemake.params.model,
        out_summary=snakemake.output.summary,
        out_table=snakemake.output.table,
        job=Job.from_snakemake(snakemake),
    )
