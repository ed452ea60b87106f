from nnems.pipeline.job import Job
from nnems.stages.opf import solve_opf_envelope

if __name__ == "__main__":
    solve_opf_envelope(
        profiles=snakemake.input.profiles,
        pv_fit=snakemake.input.pv_fit,
        network=snakemake.input.network,
        steps=int(snakemake.wildcards.steps),
        model=snakemake.params.model,
        envelope=snakemake.params.envelope,
        out_dataset=snakemake.output.dataset,
        out_summary=snakemake.output.summary,
        job=Job.from_snakemake(snakemake),
    )
