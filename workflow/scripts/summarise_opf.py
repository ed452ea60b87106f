from nnems.pipeline.job import Job
from nnems.stages.opf import summarise_opf

if __name__ == "__main__":
    summarise_opf(
        dataset=snakemake.input.dataset,
        reconciliation=snakemake.input.reconciliation,
        steps=int(snakemake.wildcards.steps),
        model=snakemake.params.model,
        network=snakemake.input.network,
        out=snakemake.output.summary,
        job=Job.from_snakemake(snakemake),
    )
