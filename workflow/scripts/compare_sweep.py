from nnems.pipeline.job import Job
from nnems.stages.sweeps import compare_sweep

if __name__ == "__main__":
    compare_sweep(
        rows=snakemake.params.rows,
        summaries=snakemake.input.summaries,
        name=snakemake.wildcards.sweep,
        out_table=snakemake.output.table,
        out_figure=snakemake.output.figure,
        job=Job.from_snakemake(snakemake),
    )
