# Helpers shared by the rules files: configuration per scenario, paths, targets. No rules.

from nnems.config import validate_all_scenarios

# Validate at parse time: a bad key stops the run here, naming the key, before any job.
SCENARIOS = validate_all_scenarios(config)
RUNS = list(SCENARIOS)


wildcard_constraints:
    run="[A-Za-z0-9][A-Za-z0-9_.-]*",


def scenario(run):
    """The merged configuration of scenario ``run``."""
    return SCENARIOS[run]


def config_section(*keys):
    """A params function returning one slice of the scenario's configuration."""

    def section(wildcards):
        value = scenario(wildcards.run)
        for key in keys:
            value = value[key]
        return value

    return section


def scenario_value(*keys):
    """Like config_section, for an input path held in the configuration."""
    return config_section(*keys)


def dg_count(wildcards):
    return len(scenario(wildcards.run)["network"]["dg_buses"])


def tracking_parent(wildcards):
    # ancient(): the parent run's file marks where to log, it is not data; a new parent run
    # (tracking switched on or off) must not rerun every job.
    return ancient(f"results/{wildcards.run}/tracking/parent_run.json")


def stage_outputs_inputs(run):
    """The targets of the inputs stage (profiles, PV fit and its figure)."""
    return [
        f"results/{run}/pv/pv_fit.json",
        f"results/{run}/figures/fig_pv_fit.png",
        f"results/{run}/profiles/profiles_5min.parquet",
    ]


def all_outputs():
    return [path for run in RUNS for path in stage_outputs_inputs(run)]
