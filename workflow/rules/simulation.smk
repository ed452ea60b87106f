# Stage 6: closed-loop simulation, the paper's 40 s cases and the month in closed loop.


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
        case_spec=sim_case_spec,
        dynamics=simulation_section("dynamics"),
        controllers=simulation_section("controllers"),
        metrics=simulation_section("metrics"),
        model=opf_model_params,
        n_panels=config_section("pv", "n_panels"),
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
        targets=simulation_section("metrics"),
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
        month=sim_month_params,
        controllers=simulation_section("controllers"),
        model=opf_model_params,
    message:
        "Driving the month in closed loop with {wildcards.controller} ({wildcards.run})"
    script:
        "../scripts/simulate_month.py"


rule summarise_sim_month:
    input:
        frames=sim_month_files,
        network="results/{run}/network/network.json",
        tracking=tracking_parent,
    output:
        summary="results/{run}/sim/month/summary.json",
        table="results/{run}/sim/month/summary.md",
    log:
        "results/{run}/logs/summarise_sim_month.log",
    benchmark:
        "results/{run}/benchmarks/summarise_sim_month.tsv"
    params:
        month=simulation_section("month"),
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


# The month again from each of simulation.month.starts: the same rules, the start's own folder.
use rule simulate_month as simulate_month_from_start with:
    output:
        frame="results/{run}/sim/month/start-{start}/{controller}.parquet",
    log:
        "results/{run}/logs/simulate_month/start-{start}_{controller}.log",
    benchmark:
        "results/{run}/benchmarks/simulate_month/start-{start}_{controller}.tsv"
    message:
        "Driving the month from start {wildcards.start} with {wildcards.controller} ({wildcards.run})"


use rule summarise_sim_month as summarise_sim_month_from_start with:
    input:
        frames=sim_month_files,
        network="results/{run}/network/network.json",
        tracking=tracking_parent,
    output:
        summary="results/{run}/sim/month/start-{start}/summary.json",
        table="results/{run}/sim/month/start-{start}/summary.md",
    log:
        "results/{run}/logs/summarise_sim_month_start-{start}.log",
    benchmark:
        "results/{run}/benchmarks/summarise_sim_month_start-{start}.tsv"
    message:
        "Summarising the month from start {wildcards.start} against the OPF ({wildcards.run})"


use rule plot_sim_month as plot_sim_month_from_start with:
    input:
        frames=sim_month_files,
        tracking=tracking_parent,
    output:
        figure=report(
            "results/{run}/figures/fig_sim_month_soc_spread_{start}.png",
            caption="../report/fig_sim_month_soc_spread.rst",
            category="Closed loop",
        ),
    log:
        "results/{run}/logs/plot_sim_month_start-{start}.log",
    benchmark:
        "results/{run}/benchmarks/plot_sim_month_start-{start}.tsv"
    message:
        "Plotting the SoC spread of the month from start {wildcards.start} ({wildcards.run})"


rule study_soc_droop_gain:
    input:
        unpack(soc_droop_gain_reference),
        profiles="results/{run}/profiles/profiles_5min.parquet",
        network="results/{run}/network/network.json",
        tracking=tracking_parent,
    output:
        study="results/{run}/sim/month/start-{start}/soc_droop_gains.json",
    log:
        "results/{run}/logs/study_soc_droop_gain/start-{start}.log",
    benchmark:
        "results/{run}/benchmarks/study_soc_droop_gain/start-{start}.tsv"
    threads: 1
    params:
        month=sim_month_params,
        controllers=simulation_section("controllers"),
        gains=simulation_section("soc_droop_gain_study", "k_soc_pu_per_pct"),
        model=opf_model_params,
    message:
        "Driving the month from start {wildcards.start} with the SoC droop at every gain "
        "of the study ({wildcards.run})"
    script:
        "../scripts/study_soc_droop_gain.py"


rule summarise_soc_droop_gain:
    input:
        unpack(soc_droop_gain_inputs),
        tracking=tracking_parent,
    output:
        summary="results/{run}/sim/soc_droop_gain_study.json",
        table="results/{run}/sim/soc_droop_gain_study.csv",
        figure=report(
            "results/{run}/figures/fig_soc_droop_gain.png",
            caption="../report/fig_soc_droop_gain.rst",
            category="Closed loop",
        ),
    log:
        "results/{run}/logs/summarise_soc_droop_gain.log",
    benchmark:
        "results/{run}/benchmarks/summarise_soc_droop_gain.tsv"
    params:
        starts=lambda wildcards: list(scenario(wildcards.run)["simulation"]["month"]["starts"]),
        limits=simulation_section("soc_droop_gain_study", "limits"),
    message:
        "Judging the SoC droop's gains and every controller's months by the same limits "
        "({wildcards.run})"
    script:
        "../scripts/summarise_soc_droop_gain.py"


rule compare_controllers:
    input:
        unpack(comparison_inputs),
        cases_summary="results/{run}/sim/cases_summary.json",
        month_summary="results/{run}/sim/month/summary.json",
        tracking=tracking_parent,
    output:
        table="results/{run}/sim/controller_comparison.csv",
        markdown="results/{run}/sim/controller_comparison.md",
        figure=report(
            "results/{run}/figures/fig_controller_comparison.png",
            caption="../report/fig_controller_comparison.rst",
            category="Closed loop",
        ),
    log:
        "results/{run}/logs/compare_controllers.log",
    benchmark:
        "results/{run}/benchmarks/compare_controllers.tsv"
    params:
        models=simulation_section("controllers", "models"),
        metrics=simulation_section("metrics"),
        month=simulation_section("month"),
    message:
        "Comparing every controller on the same cases ({wildcards.run})"
    script:
        "../scripts/compare_controllers.py"
