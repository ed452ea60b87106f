from nnems.pipeline.job import Job
from nnems.stages.simulation import compare_controllers

if __name__ == "__main__":
    starts = list(snakemake.params.month["starts"])
    compare_controllers(
        cases_summary=snakemake.input.cases_summary,
        month_summary=snakemake.input.month_summary,
        start_summaries={
            name: path for name, path in zip(starts, snakemake.input.start_summaries, strict=True)
        },
        start_frames={
            name: [p for p in snakemake.input.start_frames if f"/start-{name}/" in p]
            for name in starts
        },
        certificates=snakemake.input.get("certificates"),
        models=snakemake.params.models,
        gain_study=snakemake.input.get("soc_droop_gain_study"),
        target_pct=snakemake.params.metrics["target_reduction_pct"],
        threshold_pp=snakemake.params.month["rebalancing_threshold_pp"],
        out_csv=snakemake.output.table,
        out_md=snakemake.output.markdown,
        out_figure=snakemake.output.figure,
        job=Job.from_snakemake(snakemake),
    )
