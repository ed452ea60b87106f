from nnems.pipeline.job import Job
from nnems.stages.learning import assemble_ablation

if __name__ == "__main__":
    assemble_ablation(
        tables=list(snakemake.input.tables),
        out=snakemake.output.ablation,
        job=Job.from_snakemake(snakemake),
    )
