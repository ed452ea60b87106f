from nnems.pipeline.job import Job
from nnems.stages.opf import plan_opf_days

if __name__ == "__main__":
    plan_opf_days(
        profiles=snakemake.input.profiles,
        model=snakemake.params.model,
        network=snakemake.input.network,
        out=snakemake.output.plan,
        job=Job.from_snakemake(snakemake),
    )
