from nnems.pipeline.job import Job
from nnems.stages.inputs import plot_pv_fit

if __name__ == "__main__":
    plot_pv_fit(
        table=snakemake.input.table,
        fit=snakemake.input.fit,
        out=snakemake.output.figure,
        job=Job.from_snakemake(snakemake),
    )
