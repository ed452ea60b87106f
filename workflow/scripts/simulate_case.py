from nnems.pipeline.job import Job
from nnems.stages.simulation import simulate_case

if __name__ == "__main__":
    simulate_case(
        case=snakemake.wildcards.case,
        controller=snakemake.wildcards.controller,
        case_spec=snakemake.params.case_spec,
        dynamics=snakemake.params.dynamics,
        controllers=snakemake.params.controllers,
        metrics=snakemake.params.metrics,
        model=snakemake.params.model,
        n_panels=snakemake.params.n_panels,
        network=snakemake.input.network,
        pv_fit=snakemake.input.pv_fit,
        model_file=snakemake.input.get("model"),
        out_frame=snakemake.output.frame,
        out_metrics=snakemake.output.metrics,
        job=Job.from_snakemake(snakemake),
    )
