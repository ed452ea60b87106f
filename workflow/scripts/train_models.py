from nnems.pipeline.job import Job
from nnems.stages.learning import train_models

if __name__ == "__main__":
    train_models(
        dataset=snakemake.input.dataset,
        envelope=snakemake.input.get("envelope"),
        imbalance=list(snakemake.input.get("imbalance", [])),
        network=snakemake.input.network,
        formulation=snakemake.wildcards.formulation,
        steps=int(snakemake.wildcards.steps),
        learning=snakemake.params.learning,
        model=snakemake.params.model,
        threads=snakemake.threads,
        out_models=list(snakemake.output.models),
        out_table=snakemake.output.table,
        job=Job.from_snakemake(snakemake),
    )
