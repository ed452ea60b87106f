# Helpers shared by the rules files: the configuration per scenario, what each rule reads of
# it (params), and the paths of its inputs. No rules. The lists of targets (what `all` and the
# stage rules build) are in targets.smk.

import pandas as pd

from nnems.pipeline.config import (
    SOC_AWARE_FORMULATIONS,
    certify_learning,
    config_hash,
    fixed_point_learning,
    validate_all_scenarios,
)
from nnems.pipeline.sweeps import comparison_rows, load_sweep_scenarios, log_plan
from snakemake.logging import logger

# Validate at parse time: a bad key stops the run here, naming the key, before any job.
SCENARIOS = validate_all_scenarios(config)
RUNS = list(SCENARIOS)


def _check_parent_runs():
    """A scenario's parent run must still match its tracking settings (see
    nnems.pipeline.tracking.parent_run_mismatch): refused here, naming the file."""
    import json
    from pathlib import Path

    from nnems.pipeline.config import ConfigError
    from nnems.pipeline.tracking import TrackingSettings, parent_run_mismatch

    for run in RUNS:
        path = Path(f"results/{run}/tracking/parent_run.json")
        if not path.is_file():
            continue
        differences = parent_run_mismatch(
            TrackingSettings.from_config(SCENARIOS[run]["tracking"]), json.loads(path.read_text())
        )
        if differences:
            raise ConfigError(
                f"tracking: scenario {run}'s parent run {path} was opened with other settings "
                f"({'; '.join(differences)}). Delete {path} to open a new parent run with the "
                "current settings, or restore them."
            )


if workflow.is_main_process:
    _check_parent_runs()


# A case is one of the configured closed-loop cases: "month" and figure names are not.
SIM_CASES = sorted({case for cfg in SCENARIOS.values() for case in cfg["simulation"]["cases"]})


wildcard_constraints:
    run="[A-Za-z0-9][A-Za-z0-9_.-]*",
    steps="[0-9]+",
    digest="[0-9a-f]{16}",
    first="[0-9]{4}-[0-9]{2}-[0-9]{2}",
    last="[0-9]{4}-[0-9]{2}-[0-9]{2}",
    case="|".join(SIM_CASES),
    controller="[a-z_]+",
    start="[a-z0-9]+",
    formulation="central|decentral|central-pset|decentral-pset|central-soc|central-load|decentral-soc|decentral-soc-f|decentral-soc-fn",


def scenario(run):
    """The merged configuration of scenario ``run``."""
    return SCENARIOS[run]


# Shared inputs: scenarios whose input slice (data, period, PV, network, seed) is equal share
# one set of profiles, PV fit and network under results/shared/inputs-{digest}/, computed once
# with the first such scenario's configuration and hard-linked into each results/{run}/.
INPUT_SECTIONS = ("bases", "period", "profiles", "pv", "network", "seed")


def inputs_digest(run):
    return config_hash({key: scenario(run)[key] for key in INPUT_SECTIONS})


INPUT_OWNERS = {}
for _run in RUNS:
    INPUT_OWNERS.setdefault(inputs_digest(_run), _run)


def owner_run(wildcards):
    """The scenario a job belongs to: its own, or the owner of its shared inputs."""
    if "run" in wildcards.keys():
        return wildcards.run
    return INPUT_OWNERS[wildcards.digest]


def shared_inputs_dir(wildcards):
    return f"results/shared/inputs-{inputs_digest(wildcards.run)}"


def shared_input_files(wildcards):
    base = shared_inputs_dir(wildcards)
    return {
        "pv_fit": f"{base}/pv/pv_fit.json",
        "profiles": f"{base}/profiles/profiles_5min.parquet",
        "network": f"{base}/network/network.json",
    }


def config_section(*keys):
    """A params function returning one slice of the scenario's configuration."""

    def section(wildcards):
        value = scenario(owner_run(wildcards))
        for key in keys:
            value = value[key]
        return value

    return section


def scenario_value(*keys):
    """Like config_section, for an input path held in the configuration."""
    return config_section(*keys)


def dg_count(wildcards):
    return len(scenario(owner_run(wildcards))["network"]["dg_buses"])


def tracking_parent(wildcards):
    # ancient(): the parent run's file marks where to log, it is not data; a new parent run
    # (tracking switched on or off) must not rerun every job.
    return ancient(f"results/{owner_run(wildcards)}/tracking/parent_run.json")


def microgrid_params(wildcards):
    """What build_network reads: the bases and the network section."""
    cfg = scenario(owner_run(wildcards))
    return {key: cfg[key] for key in ("bases", "network")}


def network_source_files(wildcards):
    """The pandapower file of a network read from one (none for the CIGRE feeder)."""
    network = scenario(owner_run(wildcards))["network"]
    if network["source"] == "pandapower_json":
        return {"pandapower_json": network["pandapower_json"]}
    return {}


def opf_model_params(wildcards):
    """What the OPF reads: the microgrid, battery, period, power flow and OPF sections.

    The list of band counts is left out, so that adding a K does not rerun the others.
    """
    cfg = scenario(wildcards.run)
    opf = {**cfg["opf"], "fn_band": {k: v for k, v in cfg["opf"]["fn_band"].items() if k != "steps"}}
    opf.pop("envelope")  # read by solve_opf_envelope only (envelope_params)
    opf.pop("imbalance")  # read by solve_opf_imbalance only (imbalance_params)
    sections = ("bases", "network", "droop", "power_flow", "battery", "period")
    return {**{key: cfg[key] for key in sections}, "opf": opf}


def envelope_params(wildcards):
    """opf.envelope with the PV gains and panel count its points are drawn with."""
    cfg = scenario(wildcards.run)
    return {
        **cfg["opf"]["envelope"],
        "gains": cfg["profiles"]["gains"],
        "n_panels": cfg["pv"]["n_panels"],
    }


def imbalance_params(wildcards):
    """opf.imbalance with the envelope box it shares and the PV gains and panel count."""
    cfg = scenario(wildcards.run)
    return {
        **cfg["opf"]["imbalance"],
        "base_envelope": cfg["opf"]["envelope"],
        "gains": cfg["profiles"]["gains"],
        "n_panels": cfg["pv"]["n_panels"],
    }


def imbalance_label_params(wildcards):
    """What solve_opf_imbalance reads: imbalance_params without the study and the labels at
    small deviations, so that a change of either alone does not relabel and retrain."""
    return {
        k: v
        for k, v in imbalance_params(wildcards).items()
        if k not in ("study", "small_deviations")
    }


def imbalance_study_params(wildcards):
    """What study_opf_rebalancing reads: imbalance_params without the labels at small
    deviations, which it does not use."""
    return {k: v for k, v in imbalance_params(wildcards).items() if k != "small_deviations"}


def small_deviation_params(wildcards):
    """What solve_opf_small_deviations reads, and no more (so that changing either envelope's
    samples or seed does not solve these labels again): opf.imbalance.small_deviations, the
    box of opf.envelope, the largest deviation of opf.imbalance.envelope, the PV gains and
    panels."""
    params = imbalance_params(wildcards)
    return {
        "small_deviations": params["small_deviations"],
        "box": {k: v for k, v in params["base_envelope"].items() if k not in ("samples", "seed")},
        "soc_deviation_pp": params["envelope"]["soc_deviation_pp"],
        "gains": params["gains"],
        "n_panels": params["n_panels"],
    }


def uses_small_deviations(run):
    """The labels at small deviations are training data: solved only where a formulation of
    learning.small_deviation_formulations is trained."""
    cfg = scenario(run)
    return "learning" in cfg["stages"] and bool(cfg["learning"]["small_deviation_formulations"])


def small_deviation_labels(wildcards, formulation):
    """The labels at small deviations, for a formulation of
    learning.small_deviation_formulations (an empty list otherwise)."""
    cfg = scenario(wildcards.run)
    if formulation not in cfg["learning"]["small_deviation_formulations"]:
        return []
    return [f"results/{wildcards.run}/opf/K{wildcards.steps}/envelope_soc_small.parquet"]


def sim_month_params(wildcards):
    """simulation.month without the other starts: each month job gets only its own start's
    SoC (``start_soc_pct``, None for battery.soc_initial_pct), so that adding a start reruns
    no other month."""
    month = scenario(wildcards.run)["simulation"]["month"]
    start = wildcards.get("start")
    return {
        **{k: v for k, v in month.items() if k != "starts"},
        "start_soc_pct": month["starts"][start] if start else None,
    }


def imbalance_counts(run):
    """The band counts K with labels with imbalance (where the SoC-aware formulations train)."""
    return scenario(run)["opf"]["imbalance"]["steps"]


def formulations_at(run, steps):
    """The formulations trained at K = ``steps``: the SoC-aware ones only where the labels
    with imbalance are built."""
    return [
        f
        for f in scenario(run)["learning"]["formulations"]
        if f not in SOC_AWARE_FORMULATIONS or int(steps) in imbalance_counts(run)
    ]


def case_specs(wildcards):
    """The closed-loop cases (simulation.cases), for the envelope-coverage figure."""
    return scenario(wildcards.run)["simulation"]["cases"]


def pv_panel_count(wildcards):
    """Panels per DG of the dynamic model: the cases' P_pv, as simulate_case computes it."""
    return scenario(wildcards.run)["pv"]["n_panels"]


def uses_envelope(run):
    """The envelope is training data: labelled only where the scenario trains on it."""
    cfg = scenario(run)
    return "learning" in cfg["stages"] and bool(cfg["learning"]["envelope"])


def training_data(wildcards):
    """The month's dataset, the envelope's where learning.envelope asks for it, and the labels
    with imbalance for an SoC-aware formulation."""
    folder = f"results/{wildcards.run}/opf/K{wildcards.steps}"
    files = {"dataset": f"{folder}/dataset.parquet"}
    if uses_envelope(wildcards.run):
        files["envelope"] = f"{folder}/envelope.parquet"
    formulation = wildcards.get("formulation")
    if formulation in SOC_AWARE_FORMULATIONS:
        files["imbalance"] = [
            f"{folder}/envelope_soc.parquet",
            f"{folder}/perturbed.parquet",
            *small_deviation_labels(wildcards, formulation),
        ]
    return files


def opf_days(run):
    """The UTC days of the scenario's period."""
    period = scenario(run)["period"]
    start = pd.Timestamp(period["start"]).tz_convert("UTC")
    end = pd.Timestamp(period["end"]).tz_convert("UTC")
    steps = pd.date_range(start, end, freq=f"{period['step_minutes']}min", inclusive="left")
    return list(dict.fromkeys(steps.strftime("%Y-%m-%d")))


def opf_day_files(wildcards):
    """One file per OPF job: ``run.opf_days_per_job`` consecutive days (the last job the
    rest), named by its first and last day."""
    days = opf_days(wildcards.run)
    per_job = config["run"].get("opf_days_per_job", 1)
    return [
        f"results/{wildcards.run}/opf/K{wildcards.steps}/days/{batch[0]}_{batch[-1]}.parquet"
        for batch in (days[i : i + per_job] for i in range(0, len(days), per_job))
    ]


def band_counts(run):
    return scenario(run)["opf"]["fn_band"]["steps"]


def _learning_grid():
    """The (hidden, seed) grid of the ablation; it names outputs, so all scenarios share it."""
    grids = {
        run: (cfg["learning"]["hidden"], cfg["learning"]["seeds"])
        for run, cfg in SCENARIOS.items()
    }
    if len({repr(grid) for grid in grids.values()}) > 1:
        raise ValueError(f"learning.hidden and learning.seeds must not differ by scenario: {grids}")
    hidden, seeds = next(iter(grids.values()))
    return list(hidden), list(seeds)


LEARNING_HIDDEN, LEARNING_SEEDS = _learning_grid()


def learning_params(wildcards):
    """What training reads: the learning section without the downstream choices, so that
    changing the paper variant, the fixed-point settings or best_decentral_K retrains
    nothing. Which formulations train on the labels at small deviations is the training
    job's inputs (training_data), so that listing one retrains only that one."""
    downstream = (
        "paper_variant",
        "fixed_point",
        "best_decentral_K",
        "formulations",
        "small_deviation_formulations",
    )
    learning = scenario(wildcards.run)["learning"]
    return {k: v for k, v in learning.items() if k not in downstream}


def formulation_definition(wildcards):
    """What the formulation learns and on which inputs (nnems.learning.formulations): defined
    in code, not in the configuration, so a param, that a change of it retrains its variants
    (and only its) instead of leaving the old networks in place."""
    from nnems.learning.formulations import FORMULATIONS

    spec = FORMULATIONS[wildcards.formulation]
    return {"kind": spec.kind, "target": spec.target, "inputs": list(spec.inputs)}


def learning_model_params(wildcards):
    """The microgrid and the operating limits the physics evaluation reads; the f_n band's
    range and direction too for a formulation with an fn_lower input, which exports the band
    rule (only there, so that the band's settings do not retrain the others)."""
    from nnems.learning.formulations import FORMULATIONS

    cfg = scenario(wildcards.run)
    limits = ("v_min_pu", "v_max_pu", "f_min_pu", "f_max_pu", "sharing_error_max_pct")
    sections = ("bases", "network", "droop", "power_flow", "battery")
    opf = {key: cfg["opf"][key] for key in limits}
    formulation = wildcards.get("formulation")
    if formulation is not None and "fn_lower" in FORMULATIONS[formulation].inputs:
        opf["fn_band"] = {k: v for k, v in cfg["opf"]["fn_band"].items() if k != "steps"}
    return {**{key: cfg[key] for key in sections}, "opf": opf}


def variant_path(run, formulation, steps, hidden, seed, name="model.pt"):
    return f"results/{run}/models/{formulation}_K{steps}_h{hidden}_s{seed}/{name}"


def variant_files(name):
    """The files of every (hidden, seed) variant of one job, wildcards run/formulation/steps
    left in place (an output pattern)."""
    return [
        variant_path("{run}", "{formulation}", "{steps}", hidden, seed, name)
        for hidden in LEARNING_HIDDEN
        for seed in LEARNING_SEEDS
    ]


def ablation_tables(wildcards):
    return [
        f"results/{wildcards.run}/models/ablation/{formulation}_K{steps}.csv"
        for steps in band_counts(wildcards.run)
        for formulation in formulations_at(wildcards.run, steps)
    ]


def best_decentral_candidates(wildcards):
    learning = scenario(wildcards.run)["learning"]
    return [
        variant_path(wildcards.run, formulation, learning["best_decentral_K"], hidden, seed)
        for formulation in learning["formulations"]
        if formulation in ("decentral", "decentral-pset")
        for hidden in LEARNING_HIDDEN
        for seed in LEARNING_SEEDS
    ]


def best_decentral_steps(wildcards):
    return scenario(wildcards.run)["learning"]["best_decentral_K"]


def paper_variant(wildcards):
    """The paper's network: central, K and hidden size and seed of learning.paper_variant."""
    paper = scenario(wildcards.run)["learning"]["paper_variant"]
    return f"central_K{wildcards.steps}_h{paper['hidden']}_s{paper['seed']}"


def paper_variant_model(wildcards):
    return f"results/{wildcards.run}/models/{paper_variant(wildcards)}/model.pt"


def fixed_point_variants(wildcards):
    """The variants of the fixed-point study: the paper's, then the same K, size and seed of
    every formulation in learning.fixed_point.formulations trained at this K."""
    paper = scenario(wildcards.run)["learning"]["paper_variant"]
    studied = scenario(wildcards.run)["learning"]["fixed_point"]["formulations"]
    trained = formulations_at(wildcards.run, wildcards.steps)
    return [paper_variant(wildcards)] + [
        f"{f}_K{wildcards.steps}_h{paper['hidden']}_s{paper['seed']}" for f in studied if f in trained
    ]


def fixed_point_formulations(wildcards):
    """The formulation of each variant the fixed-point study takes, in its order."""
    return [v.split("_K")[0] for v in fixed_point_variants(wildcards)]


def fixed_point_learning_params(wildcards):
    """find_fixed_point's slice of the learning section (nnems.pipeline.config)."""
    studied = fixed_point_formulations(wildcards)
    return fixed_point_learning(config_section("learning")(wildcards), studied)


def certify_learning_params(wildcards):
    """certify_loop_gain's slice of the learning section (nnems.pipeline.config)."""
    return certify_learning(config_section("learning")(wildcards))


def fixed_point_inputs(wildcards):
    """The study's models and the rows they were trained on (with the labels with imbalance
    where an SoC-aware formulation is studied)."""
    folder = f"results/{wildcards.run}/opf/K{wildcards.steps}"
    variants = fixed_point_variants(wildcards)
    files = {
        "dataset": f"{folder}/dataset.parquet",
        "models": [f"results/{wildcards.run}/models/{v}/model.pt" for v in variants],
    }
    if uses_envelope(wildcards.run):
        files["envelope"] = f"{folder}/envelope.parquet"
    studied = fixed_point_formulations(wildcards)
    if any(f in SOC_AWARE_FORMULATIONS for f in studied):
        files["imbalance"] = [f"{folder}/envelope_soc.parquet", f"{folder}/perturbed.parquet"]
    # One file a K, for the variants of learning.small_deviation_formulations.
    small = {path for f in studied for path in small_deviation_labels(wildcards, f)}
    if small:
        (files["small_deviations"],) = small
    return files


def certificate_inputs(wildcards):
    """What certify_loop_gain reads: the study's models, the month's dataset (its largest PV
    bounds the box) and the envelope's labels (where the plant's sensitivities are measured);
    not the labels with imbalance, which the fixed-point study reads and the bound does not."""
    files = fixed_point_inputs(wildcards)
    return {key: files[key] for key in ("dataset", "models", "envelope") if key in files}


def paper_hidden(wildcards):
    return scenario(wildcards.run)["learning"]["paper_variant"]["hidden"]


def paper_steps(wildcards):
    return scenario(wildcards.run)["learning"]["paper_variant"]["K"]


def simulation_section(*keys):
    """A params function returning ``simulation.<keys>`` of the scenario: each rule reads
    only its part, so that a month setting does not rerun the 40 s cases."""
    return config_section("simulation", *keys)


def sim_case_spec(wildcards):
    return scenario(wildcards.run)["simulation"]["cases"][wildcards.case]


def sim_case_controller_files(wildcards):
    """The TorchScript model of an NN controller (none for the others)."""
    variant = scenario(wildcards.run)["simulation"]["controllers"]["models"].get(
        wildcards.controller
    )
    if variant is None:
        return {}
    return {"model": f"results/{wildcards.run}/models/{variant}/model.pt"}


def sim_case_metric_files(wildcards):
    cases = scenario(wildcards.run)["simulation"]["cases"]
    return [
        f"results/{wildcards.run}/sim/{case}/{controller}.metrics.json"
        for case, spec in cases.items()
        for controller in spec["controllers"]
    ]


def sim_case_figure_inputs(wildcards):
    spec = scenario(wildcards.run)["simulation"]["cases"][wildcards.case]
    return {
        "fixed": f"results/{wildcards.run}/sim/{wildcards.case}/fixed_droop.parquet",
        "ems": f"results/{wildcards.run}/sim/{wildcards.case}/{spec['ems']}.parquet",
    }


def sim_case_ems_label(wildcards):
    return scenario(wildcards.run)["simulation"]["cases"][wildcards.case]["ems"]


def sim_month_files(wildcards):
    """Every controller's month, from the default start or from ``wildcards.start``."""
    controllers = scenario(wildcards.run)["simulation"]["month"]["controllers"]
    start = wildcards.get("start")
    folder = f"results/{wildcards.run}/sim/month" + (f"/start-{start}" if start else "")
    return [f"{folder}/{c}.parquet" for c in controllers]


def comparison_inputs(wildcards):
    """The summaries and the months of every month start, and the loop-gain certificates
    where the learning stage builds them."""
    month = scenario(wildcards.run)["simulation"]["month"]
    starts = list(month["starts"])
    folder = f"results/{wildcards.run}/sim/month"
    files = {"start_summaries": [f"{folder}/start-{s}/summary.json" for s in starts]}
    if "learning" in scenario(wildcards.run)["stages"]:
        paper_k = scenario(wildcards.run)["learning"]["paper_variant"]["K"]
        files["certificates"] = f"results/{wildcards.run}/models/loop_certificates_K{paper_k}.json"
    files["start_frames"] = [
        f"{folder}/start-{s}/{c}.parquet" for s in starts for c in month["controllers"]
    ]
    if starts:
        files["soc_droop_gain_study"] = f"results/{wildcards.run}/sim/soc_droop_gain_study.json"
    return files


def soc_droop_gain_reference(wildcards):
    """The OPF's month from the same start, where the months run it: the reference of the
    gain study's regret and rebalancing ratio."""
    if "opf" not in scenario(wildcards.run)["simulation"]["month"]["controllers"]:
        return {}
    return {"reference": f"results/{wildcards.run}/sim/month/start-{wildcards.start}/opf.parquet"}


def soc_droop_gain_inputs(wildcards):
    """Every start's SoC droop gain study and the same start's summary of the months."""
    folder = f"results/{wildcards.run}/sim/month"
    starts = list(scenario(wildcards.run)["simulation"]["month"]["starts"])
    return {
        "studies": [f"{folder}/start-{s}/soc_droop_gains.json" for s in starts],
        "start_summaries": [f"{folder}/start-{s}/summary.json" for s in starts],
    }


def sweep_rows(wildcards):
    """The compared rows: scenario, band count K and grid point, one per summary."""
    return SWEEPS[wildcards.sweep]["rows"]


def sweep_summaries(wildcards):
    return [
        f"results/{row['scenario']}/opf/K{row['K']}/summary.json"
        for row in SWEEPS[wildcards.sweep]["rows"]
    ]
