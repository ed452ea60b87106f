from nnems.pipeline.job import Job
from nnems.stages.simulation import plot_sim_month

if __name__ == "__main__":
    plot_sim_month(
        frames=list(snakemake.input.frames),
        out=snakemake.output.figure,
        job=Job.from_snakemake(snakemake),
    )
