from nnems.pipeline.job import Job
from nnems.stages.opf import solve_opf_days

if __name__ == "__main__":
    solve_opf_days(
        profiles=snakemake.input.profiles,
        plan=snakemake.input.plan,
        first_day=snakemake.wildcards.first,
        last_day=snakemake.wildcards.last,
        steps=int(snakemake.wildcards.steps),
        model=snakemake.params.model,
        network=snakemake.input.network,
        threads=snakemake.threads,
        out=snakemake.output.days,
        job=Job.from_snakemake(snakemake),
    )
