# Helpers shared by the rules files: configuration per scenario, paths, targets. No rules.

import pandas as pd

from nnems.config import config_hash, validate_all_scenarios

# Validate at parse time: a bad key stops the run here, naming the key, before any job.
SCENARIOS = validate_all_scenarios(config)
RUNS = list(SCENARIOS)


wildcard_constraints:
    run="[A-Za-z0-9][A-Za-z0-9_.-]*",
    steps="[0-9]+",
    day="[0-9]{4}-[0-9]{2}-[0-9]{2}",


def scenario(run):
    """The merged configuration of scenario ``run``."""
    return SCENARIOS[run]


def scenario_config_hash(wildcards):
    return config_hash(scenario(wildcards.run))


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


def microgrid_params(wildcards):
    cfg = scenario(wildcards.run)
    return {key: cfg[key] for key in ("bases", "network", "droop")}


def opf_model_params(wildcards):
    """What the OPF reads: the microgrid, battery, period, power flow and OPF sections.

    The list of band counts is left out, so that adding a K does not rerun the others.
    """
    cfg = scenario(wildcards.run)
    opf = {**cfg["opf"], "fn_band": {k: v for k, v in cfg["opf"]["fn_band"].items() if k != "steps"}}
    sections = ("bases", "network", "droop", "power_flow", "battery", "period")
    return {**{key: cfg[key] for key in sections}, "opf": opf}


def opf_days(run):
    """The UTC days of the scenario's period, one OPF job each."""
    period = scenario(run)["period"]
    start = pd.Timestamp(period["start"]).tz_convert("UTC")
    end = pd.Timestamp(period["end"]).tz_convert("UTC")
    steps = pd.date_range(start, end, freq=f"{period['step_minutes']}min", inclusive="left")
    return list(dict.fromkeys(steps.strftime("%Y-%m-%d")))


def opf_day_files(wildcards):
    return [
        f"results/{wildcards.run}/opf/K{wildcards.steps}/days/{day}.parquet"
        for day in opf_days(wildcards.run)
    ]


def band_counts(run):
    return scenario(run)["opf"]["fn_band"]["steps"]


def stage_outputs_opf(run):
    """Datasets, summaries and OPF figures of every band count K."""
    outputs = []
    for steps in band_counts(run):
        outputs += [
            f"results/{run}/opf/K{steps}/dataset.parquet",
            f"results/{run}/opf/K{steps}/summary.json",
        ]
    for steps in scenario(run)["figures"]["opf_steps"]:
        outputs += [
            f"results/{run}/figures/fig_opf_month_K{steps}.png",
            f"results/{run}/figures/fig_droop_effect_K{steps}.png",
            f"results/{run}/figures/fig_fn_surface_K{steps}.png",
        ]
    return outputs


def stage_outputs_inputs(run):
    """The targets of the inputs stage (profiles, PV fit and its figure)."""
    return [
        f"results/{run}/pv/pv_fit.json",
        f"results/{run}/figures/fig_pv_fit.png",
        f"results/{run}/profiles/profiles_5min.parquet",
        f"results/{run}/network/network.json",
    ]


def all_outputs():
    return [
        path
        for run in RUNS
        for stage in (stage_outputs_inputs, stage_outputs_opf)
        for path in stage(run)
    ]
