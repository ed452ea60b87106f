from nnems.pipeline.job import Job
from nnems.stages.opf import solve_opf_imbalance

if __name__ == "__main__":
    solve_opf_imbalance(
        profiles=snakemake.input.profiles,
        pv_fit=snakemake.input.pv_fit,
        network=snakemake.input.network,
        steps=int(snakemake.wildcards.steps),
        model=snakemake.params.model,
        imbalance=snakemake.params.imbalance,
        out_envelope=snakemake.output.envelope,
        out_perturbed=snakemake.output.perturbed,
        out_summary=snakemake.output.summary,
        job=Job.from_snakemake(snakemake),
    )
