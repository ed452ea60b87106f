from nnems.stages.figures import plot_fn_surface_figure
from nnems.stages.job import Job

if __name__ == "__main__":
    plot_fn_surface_figure(
        dataset=snakemake.input.dataset,
        steps=int(snakemake.wildcards.steps),
        out=snakemake.output.figure,
        job=Job.from_snakemake(snakemake),
    )
