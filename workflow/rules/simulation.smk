# Stage 6: closed-loop simulation, the paper's 40 s cases and the month in closed loop.
# Helpers first (the lead moves them to common.smk); rules after.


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
    controllers = scenario(wildcards.run)["simulation"]["month"]["controllers"]
    return [f"results/{wildcards.run}/sim/month/{c}.parquet" for c in controllers]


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
    return outputs


wildcard_constraints:
    case="[a-z_]+",
    controller="[a-z_]+",


rule simulate_case:
    input:
        unpack(sim_case_controller_files),
        network="results/{run}/network/network.json",
        pv_fit="results/{run}/pv/pv_fit.json",
        tracking=tracking_parent,
    output:
        frame="results/{run}/sim/{case}/{controller}.parquet",
        metrics="results/{run}/sim/{case}/{controller}.metrics.json",
    log:
        "results/{run}/logs/simulate_case/{case}_{controller}.log",
    benchmark:
        "results/{run}/benchmarks/simulate_case/{case}_{controller}.tsv"
    threads: 1
    params:
        simulation=config_section("simulation"),
        model=opf_model_params,
    message:
        "Simulating the {wildcards.case} case with {wildcards.controller} ({wildcards.run})"
    script:
        "../scripts/simulate_case.py"


rule summarise_sim_cases:
    input:
        metrics=sim_case_metric_files,
        tracking=tracking_parent,
    output:
        summary="results/{run}/sim/cases_summary.json",
    log:
        "results/{run}/logs/summarise_sim_cases.log",
    benchmark:
        "results/{run}/benchmarks/summarise_sim_cases.tsv"
    params:
        simulation=config_section("simulation"),
    message:
        "Summarising the closed-loop cases against fixed droop ({wildcards.run})"
    script:
        "../scripts/summarise_sim_cases.py"


rule plot_sim_case:
    input:
        unpack(sim_case_figure_inputs),
        tracking=tracking_parent,
    output:
        figure=report(
            "results/{run}/figures/fig_sim_{case}.png",
            caption="../report/fig_sim_case.rst",
            category="Closed loop",
        ),
    log:
        "results/{run}/logs/plot_sim_case/{case}.log",
    benchmark:
        "results/{run}/benchmarks/plot_sim_case/{case}.tsv"
    params:
        ems_label=sim_case_ems_label,
    message:
        "Plotting the {wildcards.case} case, NN-EMS against fixed droop ({wildcards.run})"
    script:
        "../scripts/plot_sim_case.py"


rule simulate_month:
    input:
        unpack(sim_case_controller_files),
        profiles="results/{run}/profiles/profiles_5min.parquet",
        network="results/{run}/network/network.json",
        tracking=tracking_parent,
    output:
        frame="results/{run}/sim/month/{controller}.parquet",
    log:
        "results/{run}/logs/simulate_month/{controller}.log",
    benchmark:
        "results/{run}/benchmarks/simulate_month/{controller}.tsv"
    threads: 1
    params:
        simulation=config_section("simulation"),
        model=opf_model_params,
    message:
        "Driving the month in closed loop with {wildcards.controller} ({wildcards.run})"
    script:
        "../scripts/simulate_month.py"


rule summarise_sim_month:
    input:
        frames=sim_month_files,
        tracking=tracking_parent,
    output:
        summary="results/{run}/sim/month/summary.json",
        table="results/{run}/sim/month/summary.md",
    log:
        "results/{run}/logs/summarise_sim_month.log",
    benchmark:
        "results/{run}/benchmarks/summarise_sim_month.tsv"
    params:
        simulation=config_section("simulation"),
        model=opf_model_params,
    message:
        "Summarising the month in closed loop against the OPF ({wildcards.run})"
    script:
        "../scripts/summarise_sim_month.py"


rule plot_sim_month:
    input:
        frames=sim_month_files,
        tracking=tracking_parent,
    output:
        figure=report(
            "results/{run}/figures/fig_sim_month_soc_spread.png",
            caption="../report/fig_sim_month_soc_spread.rst",
            category="Closed loop",
        ),
    log:
        "results/{run}/logs/plot_sim_month.log",
    benchmark:
        "results/{run}/benchmarks/plot_sim_month.tsv"
    message:
        "Plotting the SoC spread of the month per controller ({wildcards.run})"
    script:
        "../scripts/plot_sim_month.py"
