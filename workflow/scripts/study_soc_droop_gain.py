from nnems.pipeline.job import Job
from nnems.stages.simulation import study_soc_droop_gain

if __name__ == "__main__":
    study_soc_droop_gain(
        start=snakemake.wildcards.start,
        profiles=snakemake.input.profiles,
        reference=snakemake.input.get("reference"),
        month=snakemake.params.month,
        controllers=snakemake.params.controllers,
        gains=snakemake.params.gains,
        model=snakemake.params.model,
        network=snakemake.input.network,
        out=snakemake.output.study,
        job=Job.from_snakemake(snakemake),
    )
