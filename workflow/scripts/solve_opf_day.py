from nnems.pipeline.job import Job
from nnems.stages.opf import solve_opf_day

if __name__ == "__main__":
    solve_opf_day(
        profiles=snakemake.input.profiles,
        plan=snakemake.input.plan,
        day=snakemake.wildcards.day,
        steps=int(snakemake.wildcards.steps),
        model=snakemake.params.model,
        network=snakemake.input.network,
        threads=snakemake.threads,
        out=snakemake.output.day,
        job=Job.from_snakemake(snakemake),
    )
