from nnems.pipeline.job import Job
from nnems.stages.learning import plot_ablation_hidden

if __name__ == "__main__":
    plot_ablation_hidden(
        ablation=snakemake.input.ablation,
        steps=int(snakemake.params.steps),
        out=snakemake.output.figure,
        job=Job.from_snakemake(snakemake),
    )
