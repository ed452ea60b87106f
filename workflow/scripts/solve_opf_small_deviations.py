from nnems.pipeline.job import Job
from nnems.stages.opf import solve_opf_small_deviations

if __name__ == "__main__":
    solve_opf_small_deviations(
        profiles=snakemake.input.profiles,
        pv_fit=snakemake.input.pv_fit,
        network=snakemake.input.network,
        steps=int(snakemake.wildcards.steps),
        model=snakemake.params.model,
        small=snakemake.params.small,
        out_envelope=snakemake.output.envelope,
        out_summary=snakemake.output.summary,
        job=Job.from_snakemake(snakemake),
    )
