from nnems.pipeline.job import Job
from nnems.stages.simulation import plot_month_job

if __name__ == "__main__":
    plot_month_job(
        frames=list(snakemake.input.frames),
        out=snakemake.output.figure,
        job=Job.from_snakemake(snakemake),
    )
