from nnems.pipeline.job import Job
from nnems.stages.learning import plot_ablation_k

if __name__ == "__main__":
    plot_ablation_k(
        ablation=snakemake.input.ablation,
        hidden=int(snakemake.params.hidden),
        out=snakemake.output.figure,
        job=Job.from_snakemake(snakemake),
    )
