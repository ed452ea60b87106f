from nnems.pipeline.job import Job
from nnems.stages.opf import study_opf_rebalancing

if __name__ == "__main__":
    study_opf_rebalancing(
        profiles=snakemake.input.profiles,
        network=snakemake.input.network,
        perturbed=snakemake.input.perturbed,
        steps=int(snakemake.wildcards.steps),
        model=snakemake.params.model,
        imbalance=snakemake.params.imbalance,
        out_summary=snakemake.output.summary,
        out_spread=snakemake.output.spread,
        out_figure=snakemake.output.figure,
        job=Job.from_snakemake(snakemake),
    )
