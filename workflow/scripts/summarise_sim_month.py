from nnems.pipeline.job import Job
from nnems.stages.simulation import summarise_sim_month

if __name__ == "__main__":
    summarise_sim_month(
        frames=list(snakemake.input.frames),
        month=snakemake.params.month,
        model=snakemake.params.model,
        network=snakemake.input.network,
        out_summary=snakemake.output.summary,
        out_table=snakemake.output.table,
        job=Job.from_snakemake(snakemake),
    )
