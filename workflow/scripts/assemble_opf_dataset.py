from nnems.pipeline.job import Job
from nnems.stages.opf import assemble_opf_dataset

if __name__ == "__main__":
    assemble_opf_dataset(
        days=list(snakemake.input.days),
        profiles=snakemake.input.profiles,
        steps=int(snakemake.wildcards.steps),
        model=snakemake.params.model,
        network=snakemake.input.network,
        out_dataset=snakemake.output.dataset,
        out_reconciliation=snakemake.output.reconciliation,
        job=Job.from_snakemake(snakemake),
    )
