from nnems.pipeline.job import Job
from nnems.stages.learning import find_fixed_point

if __name__ == "__main__":
    find_fixed_point(
        dataset=snakemake.input.dataset,
        envelope=snakemake.input.get("envelope"),
        imbalance=list(snakemake.input.get("imbalance", [])),
        small_deviations=snakemake.input.get("small_deviations"),
        network=snakemake.input.network,
        model_files=list(snakemake.input.models),
        steps=int(snakemake.wildcards.steps),
        variants=list(snakemake.params.variants),
        learning=snakemake.params.learning,
        model=snakemake.params.model,
        ems=snakemake.params.ems,
        cases=snakemake.params.cases,
        out=snakemake.output.fixed_point,
        job=Job.from_snakemake(snakemake),
    )
