from nnems.pipeline.config import scenario_config
from nnems.pipeline.job import configure_logging
from nnems.pipeline.sweeps import sweep_points
from nnems.pipeline.tracking import TrackingSettings, start_parent_run

if __name__ == "__main__":
    configure_logging(snakemake.log[0])
    scenario = scenario_config(snakemake.config, snakemake.wildcards.run)
    start_parent_run(
        settings=TrackingSettings.from_config(scenario["tracking"]),
        scenario=snakemake.wildcards.run,
        scenario_config=scenario,
        out=snakemake.output.parent,
        sweep=sweep_points(snakemake.config["run"]["sweeps"]).get(snakemake.wildcards.run),
    )
