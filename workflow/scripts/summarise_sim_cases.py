from nnems.pipeline.job import Job
from nnems.stages.simulation import summarise_sim_cases

if __name__ == "__main__":
    summarise_sim_cases(
        metrics=list(snakemake.input.metrics),
        targets=snakemake.params.targets,
        out=snakemake.output.summary,
        job=Job.from_snakemake(snakemake),
    )
