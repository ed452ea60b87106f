from nnems.stages.figures import plot_opf_month_figure
from nnems.stages.job import Job

if __name__ == "__main__":
    plot_opf_month_figure(
        dataset=snakemake.input.dataset,
        steps=int(snakemake.wildcards.steps),
        out=snakemake.output.figure,
        job=Job.from_snakemake(snakemake),
    )
