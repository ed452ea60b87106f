from nnems.pipeline.job import Job
from nnems.stages.learning import find_fixed_point

if __name__ == "__main__":
    find_fixed_point(
        dataset=snakemake.input.dataset,
        envelope=snakemake.input.get("envelope"),
        network=snakemake.input.network,
        model_file=snakemake.input.model,
        steps=int(snakemake.wildcards.steps),
        variant=snakemake.params.variant,
        learning=snakemake.params.learning,
        model=snakemake.params.model,
        out=snakemake.output.fixed_point,
        job=Job.from_snakemake(snakemake),
    )
