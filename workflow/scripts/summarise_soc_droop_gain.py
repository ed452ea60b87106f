from nnems.pipeline.job import Job
from nnems.stages.simulation import summarise_soc_droop_gain

if __name__ == "__main__":
    starts = snakemake.params.starts
    summarise_soc_droop_gain(
        study_files=dict(zip(starts, snakemake.input.studies, strict=True)),
        start_summaries=dict(zip(starts, snakemake.input.start_summaries, strict=True)),
        limits=snakemake.params.limits,
        out_summary=snakemake.output.summary,
        out_table=snakemake.output.table,
        out_figure=snakemake.output.figure,
        job=Job.from_snakemake(snakemake),
    )
