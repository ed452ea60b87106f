# The targets: what `all`, `opf`, `train`, `simulate` and `compare` build, per scenario and
# stage. Helpers only, no rules; the configuration getters are in common.smk.


def stage_outputs_opf(run):
    """Datasets, summaries and OPF figures of every band count K."""
    outputs = []
    for steps in band_counts(run):
        outputs += [
            f"results/{run}/opf/K{steps}/dataset.parquet",
            f"results/{run}/opf/K{steps}/summary.json",
        ]
        if uses_envelope(run):
            outputs.append(f"results/{run}/opf/K{steps}/envelope_summary.json")
    for steps in imbalance_counts(run):
        outputs += [
            f"results/{run}/opf/K{steps}/imbalance_summary.json",
            f"results/{run}/opf/K{steps}/rebalancing.json",
            f"results/{run}/figures/fig_opf_rebalancing_K{steps}.png",
        ]
        if uses_small_deviations(run):
            outputs.append(f"results/{run}/opf/K{steps}/small_deviation_summary.json")
    for steps in scenario(run)["figures"]["opf_steps"]:
        outputs += [
            f"results/{run}/figures/fig_opf_month_K{steps}.png",
            f"results/{run}/figures/fig_droop_effect_K{steps}.png",
            f"results/{run}/figures/fig_fn_surface_K{steps}.png",
        ]
        if uses_envelope(run):
            outputs.append(f"results/{run}/figures/fig_envelope_coverage_K{steps}.png")
    return outputs


def stage_outputs_inputs(run):
    """The targets of the inputs stage (profiles, PV fit and its figure)."""
    return [
        f"results/{run}/pv/pv_fit.json",
        f"results/{run}/figures/fig_pv_fit.png",
        f"results/{run}/profiles/profiles_5min.parquet",
        f"results/{run}/network/network.json",
    ]


def stage_outputs_learning(run):
    """Every variant, the ablation table and figures, the best decentralised model and the
    closed-loop fixed point of the paper variant."""
    learning = scenario(run)["learning"]
    outputs = [
        variant_path(run, formulation, steps, hidden, seed, name)
        for steps in band_counts(run)
        for formulation in formulations_at(run, steps)
        for hidden in LEARNING_HIDDEN
        for seed in LEARNING_SEEDS
        for name in ("model.pt", "metrics.json", "model_card.md")
    ]
    outputs += [
        f"results/{run}/models/ablation.csv",
        f"results/{run}/models/fixed_point_K{learning['paper_variant']['K']}.json",
        f"results/{run}/models/loop_certificates_K{learning['paper_variant']['K']}.json",
        f"results/{run}/figures/fig_loop_certificate_K{learning['paper_variant']['K']}.png",
        f"results/{run}/figures/fig_ablation_K.png",
        f"results/{run}/figures/fig_ablation_hidden.png",
    ]
    if any(f in ("decentral", "decentral-pset") for f in learning["formulations"]):
        outputs += [
            f"results/{run}/models/best_decentral/model.pt",
            f"results/{run}/models/best_decentral/model_card.md",
            f"results/{run}/models/best_decentral/selection.json",
        ]
    return outputs


def stage_outputs_simulation(run):
    """Every case x controller, the summaries, the month and the figures."""
    sim = scenario(run)["simulation"]
    outputs = [f"results/{run}/sim/cases_summary.json"]
    for case, spec in sim["cases"].items():
        outputs.append(f"results/{run}/figures/fig_sim_{case}.png")
        outputs += [f"results/{run}/sim/{case}/{c}.parquet" for c in spec["controllers"]]
    outputs += [
        f"results/{run}/sim/month/summary.json",
        f"results/{run}/sim/month/summary.md",
        f"results/{run}/figures/fig_sim_month_soc_spread.png",
    ]
    for start in sim["month"]["starts"]:
        outputs += [
            f"results/{run}/sim/month/start-{start}/summary.json",
            f"results/{run}/figures/fig_sim_month_soc_spread_{start}.png",
        ]
    outputs += [
        f"results/{run}/sim/controller_comparison.csv",
        f"results/{run}/figures/fig_controller_comparison.png",
    ]
    if sim["month"]["starts"]:
        outputs += [
            f"results/{run}/sim/soc_droop_gain_study.csv",
            f"results/{run}/figures/fig_soc_droop_gain.png",
        ]
    return outputs


# Sweeps: name -> its points and the rows of its comparison (scenario x K), for the rule.
_SWEEP_MEMBERS = {}
for _member in load_sweep_scenarios(config["run"]["sweeps"]):
    _SWEEP_MEMBERS.setdefault(_member.sweep, []).append(_member)
SWEEPS = {
    name: {"members": members, "rows": comparison_rows(members, SCENARIOS)}
    for name, members in _SWEEP_MEMBERS.items()
}

# The size of the run, once per invocation (not again in every job of a cluster run).
if workflow.is_main_process:
    log_plan(
        log=logger,
        configs=SCENARIOS,
        days=opf_days,
        input_sets=len(INPUT_OWNERS),
        sweeps={name: [m.name for m in s["members"]] for name, s in SWEEPS.items()},
        warn_scenarios=config["run"]["sweep_warn_scenarios"],
    )


def sweep_targets():
    return [
        path
        for name in SWEEPS
        for path in (f"results/comparison/{name}.csv", f"results/comparison/fig_{name}.png")
    ]


STAGE_OUTPUTS = {
    "inputs": stage_outputs_inputs,
    "opf": stage_outputs_opf,
    "learning": stage_outputs_learning,
    "simulation": stage_outputs_simulation,
}


def stage_targets(stage):
    """The outputs of one stage for every scenario that builds it."""
    return [
        path
        for run in RUNS
        if stage in scenario(run)["stages"]
        for path in STAGE_OUTPUTS[stage](run)
    ]


def all_outputs():
    return [path for stage in STAGE_OUTPUTS for path in stage_targets(stage)]
