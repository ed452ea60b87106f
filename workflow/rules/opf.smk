# Stages 3-4: the MILP OPF per 5-minute step, days in parallel, one dataset per band count K.


rule plan_opf_days:
    input:
        profiles="results/{run}/profiles/profiles_5min.parquet",
        network="results/{run}/network/network.json",
    output:
        plan="results/{run}/opf/day_starts.json",
    log:
        "results/{run}/logs/plan_opf_days.log",
    benchmark:
        "results/{run}/benchmarks/plan_opf_days.tsv"
    params:
        model=opf_model_params,
    message:
        "Assuming each day's starting SoC from the aggregate energy balance ({wildcards.run})"
    script:
        "../scripts/plan_opf_days.py"


rule solve_opf_days:
    input:
        profiles="results/{run}/profiles/profiles_5min.parquet",
        plan="results/{run}/opf/day_starts.json",
        network="results/{run}/network/network.json",
    output:
        days="results/{run}/opf/K{steps}/days/{first}_{last}.parquet",
    log:
        "results/{run}/logs/solve_opf_days/K{steps}_{first}_{last}.log",
    benchmark:
        "results/{run}/benchmarks/solve_opf_days/K{steps}_{first}_{last}.tsv"
    group:
        "opf_days"
    threads: 1
    resources:
        mem_mb=600,
        runtime=10,
    params:
        model=opf_model_params,
    message:
        "Solving the OPF of the days {wildcards.first} to {wildcards.last} with "
        "K={wildcards.steps} f_n bands ({wildcards.run})"
    script:
        "../scripts/solve_opf_days.py"


rule assemble_opf_dataset:
    input:
        days=opf_day_files,
        profiles="results/{run}/profiles/profiles_5min.parquet",
        network="results/{run}/network/network.json",
    output:
        dataset="results/{run}/opf/K{steps}/dataset.parquet",
        reconciliation="results/{run}/opf/K{steps}/reconciliation.json",
    log:
        "results/{run}/logs/assemble_opf_dataset/K{steps}.log",
    benchmark:
        "results/{run}/benchmarks/assemble_opf_dataset/K{steps}.tsv"
    params:
        model=opf_model_params,
    message:
        "Chaining the days of K={wildcards.steps} against their true starting SoC ({wildcards.run})"
    script:
        "../scripts/assemble_opf_dataset.py"


rule solve_opf_envelope:
    input:
        profiles="results/{run}/profiles/profiles_5min.parquet",
        pv_fit="results/{run}/pv/pv_fit.json",
        network="results/{run}/network/network.json",
        tracking=tracking_parent,
    output:
        dataset="results/{run}/opf/K{steps}/envelope.parquet",
        summary="results/{run}/opf/K{steps}/envelope_summary.json",
    log:
        "results/{run}/logs/solve_opf_envelope/K{steps}.log",
    benchmark:
        "results/{run}/benchmarks/solve_opf_envelope/K{steps}.tsv"
    threads: 1
    resources:
        mem_mb=600,
    params:
        model=opf_model_params,
        envelope=envelope_params,
    message:
        "Solving the OPF over the operating envelope with K={wildcards.steps} f_n bands ({wildcards.run})"
    script:
        "../scripts/solve_opf_envelope.py"


rule solve_opf_imbalance:
    input:
        profiles="results/{run}/profiles/profiles_5min.parquet",
        pv_fit="results/{run}/pv/pv_fit.json",
        network="results/{run}/network/network.json",
        tracking=tracking_parent,
    output:
        envelope="results/{run}/opf/K{steps}/envelope_soc.parquet",
        perturbed="results/{run}/opf/K{steps}/perturbed.parquet",
        summary="results/{run}/opf/K{steps}/imbalance_summary.json",
    log:
        "results/{run}/logs/solve_opf_imbalance/K{steps}.log",
    benchmark:
        "results/{run}/benchmarks/solve_opf_imbalance/K{steps}.tsv"
    threads: 1
    resources:
        mem_mb=600,
    params:
        model=opf_model_params,
        imbalance=imbalance_label_params,
    message:
        "Solving the OPF from unequal SoCs, K={wildcards.steps}: perturbed starts and the "
        "SoC-deviation envelope ({wildcards.run})"
    script:
        "../scripts/solve_opf_imbalance.py"


rule solve_opf_small_deviations:
    input:
        profiles="results/{run}/profiles/profiles_5min.parquet",
        pv_fit="results/{run}/pv/pv_fit.json",
        network="results/{run}/network/network.json",
        tracking=tracking_parent,
    output:
        envelope="results/{run}/opf/K{steps}/envelope_soc_small.parquet",
        summary="results/{run}/opf/K{steps}/small_deviation_summary.json",
    log:
        "results/{run}/logs/solve_opf_small_deviations/K{steps}.log",
    benchmark:
        "results/{run}/benchmarks/solve_opf_small_deviations/K{steps}.tsv"
    threads: 1
    resources:
        mem_mb=600,
    params:
        model=opf_model_params,
        small=small_deviation_params,
    message:
        "Solving the OPF at small SoC deviations, K={wildcards.steps} ({wildcards.run})"
    script:
        "../scripts/solve_opf_small_deviations.py"


rule study_opf_rebalancing:
    input:
        profiles="results/{run}/profiles/profiles_5min.parquet",
        network="results/{run}/network/network.json",
        perturbed="results/{run}/opf/K{steps}/perturbed.parquet",
        tracking=tracking_parent,
    output:
        summary="results/{run}/opf/K{steps}/rebalancing.json",
        spread="results/{run}/opf/K{steps}/rebalancing_spread.parquet",
        figure=report(
            "results/{run}/figures/fig_opf_rebalancing_K{steps}.png",
            caption="../report/fig_opf_rebalancing.rst",
            category="OPF",
        ),
    log:
        "results/{run}/logs/study_opf_rebalancing/K{steps}.log",
    benchmark:
        "results/{run}/benchmarks/study_opf_rebalancing/K{steps}.tsv"
    threads: 1
    resources:
        mem_mb=600,
    params:
        model=opf_model_params,
        imbalance=imbalance_study_params,
    message:
        "How fast the OPF rebalances against the voltage ceiling and capacities, "
        "K={wildcards.steps} ({wildcards.run})"
    script:
        "../scripts/study_opf_rebalancing.py"


rule summarise_opf:
    input:
        dataset="results/{run}/opf/K{steps}/dataset.parquet",
        reconciliation="results/{run}/opf/K{steps}/reconciliation.json",
        network="results/{run}/network/network.json",
        tracking=tracking_parent,
    output:
        summary="results/{run}/opf/K{steps}/summary.json",
    log:
        "results/{run}/logs/summarise_opf/K{steps}.log",
    benchmark:
        "results/{run}/benchmarks/summarise_opf/K{steps}.tsv"
    params:
        model=opf_model_params,
    message:
        "Summarising the month of K={wildcards.steps} against the paper ({wildcards.run})"
    script:
        "../scripts/summarise_opf.py"


rule plot_opf_month:
    input:
        dataset="results/{run}/opf/K{steps}/dataset.parquet",
        tracking=tracking_parent,
    output:
        figure=report(
            "results/{run}/figures/fig_opf_month_K{steps}.png",
            caption="../report/fig_opf_month.rst",
            category="OPF",
        ),
    log:
        "results/{run}/logs/plot_opf_month/K{steps}.log",
    benchmark:
        "results/{run}/benchmarks/plot_opf_month/K{steps}.tsv"
    message:
        "Plotting the month of OPF inputs and outputs, K={wildcards.steps} ({wildcards.run})"
    script:
        "../scripts/plot_opf_month.py"


rule plot_droop_effect:
    input:
        dataset="results/{run}/opf/K{steps}/dataset.parquet",
        tracking=tracking_parent,
    output:
        figure=report(
            "results/{run}/figures/fig_droop_effect_K{steps}.png",
            caption="../report/fig_droop_effect.rst",
            category="OPF",
        ),
    log:
        "results/{run}/logs/plot_droop_effect/K{steps}.log",
    benchmark:
        "results/{run}/benchmarks/plot_droop_effect/K{steps}.tsv"
    message:
        "Plotting f against P_inv for K={wildcards.steps} ({wildcards.run})"
    script:
        "../scripts/plot_droop_effect.py"


rule plot_envelope_coverage:
    input:
        dataset="results/{run}/opf/K{steps}/dataset.parquet",
        envelope="results/{run}/opf/K{steps}/envelope.parquet",
        pv_fit="results/{run}/pv/pv_fit.json",
        tracking=tracking_parent,
    output:
        figure=report(
            "results/{run}/figures/fig_envelope_coverage_K{steps}.png",
            caption="../report/fig_envelope_coverage.rst",
            category="OPF",
        ),
    log:
        "results/{run}/logs/plot_envelope_coverage/K{steps}.log",
    benchmark:
        "results/{run}/benchmarks/plot_envelope_coverage/K{steps}.tsv"
    params:
        cases=case_specs,
        n_panels=pv_panel_count,
    message:
        "Plotting where the month's and the envelope's labels lie, K={wildcards.steps} ({wildcards.run})"
    script:
        "../scripts/plot_envelope_coverage.py"


rule plot_fn_surface:
    input:
        dataset="results/{run}/opf/K{steps}/dataset.parquet",
        tracking=tracking_parent,
    output:
        figure=report(
            "results/{run}/figures/fig_fn_surface_K{steps}.png",
            caption="../report/fig_fn_surface.rst",
            category="OPF",
        ),
    log:
        "results/{run}/logs/plot_fn_surface/K{steps}.log",
    benchmark:
        "results/{run}/benchmarks/plot_fn_surface/K{steps}.tsv"
    message:
        "Plotting f_n over (P_pv1, f) for K={wildcards.steps} ({wildcards.run})"
    script:
        "../scripts/plot_fn_surface.py"
