from nnems.pipeline.job import Job
from nnems.stages.figures import plot_fn_surface

if __name__ == "__main__":
    plot_fn_surface(
        dataset=snakemake.input.dataset,
        steps=int(snakemake.wildcards.steps),
        out=snakemake.output.figure,
        job=Job.from_snakemake(snakemake),
    )
