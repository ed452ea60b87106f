from nnems.stages.job import Job
from nnems.stages.sweeps import compare_sweep

if __name__ == "__main__":
    compare_sweep(
        summaries=dict(zip(snakemake.params.members, snakemake.input.summaries, strict=True)),
        grid=snakemake.params.grid,
        name=snakemake.wildcards.sweep,
        out_table=snakemake.output.table,
        out_figure=snakemake.output.figure,
        job=Job.from_snakemake(snakemake),
    )
