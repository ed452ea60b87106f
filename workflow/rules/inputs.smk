# Stage 1-2: the PV panel line and the 5-minute profiles of irradiance, PV power and load.


rule fit_pv_panel:
    input:
        table=scenario_value("pv", "table"),
        tracking=tracking_parent,
    output:
        fit="results/shared/inputs-{digest}/pv/pv_fit.json",
    log:
        "results/shared/inputs-{digest}/logs/fit_pv_panel.log",
    benchmark:
        "results/shared/inputs-{digest}/benchmarks/fit_pv_panel.tsv"
    params:
        pv=config_section("pv"),
    message:
        "Fitting the PV panel line to the module table (inputs {wildcards.digest})"
    script:
        "../scripts/fit_pv_panel.py"


rule plot_pv_fit:
    input:
        table=scenario_value("pv", "table"),
        fit="results/{run}/pv/pv_fit.json",
        tracking=tracking_parent,
    output:
        figure=report(
            "results/{run}/figures/fig_pv_fit.png",
            caption="../report/fig_pv_fit.rst",
            category="Inputs",
        ),
    log:
        "results/{run}/logs/plot_pv_fit.log",
    benchmark:
        "results/{run}/benchmarks/plot_pv_fit.tsv"
    message:
        "Plotting the module table against its fitted line ({wildcards.run})"
    script:
        "../scripts/plot_pv_fit.py"


rule build_profiles:
    input:
        irradiance=scenario_value("profiles", "irradiance", "path"),
        load=scenario_value("profiles", "load", "path"),
        pv_fit="results/shared/inputs-{digest}/pv/pv_fit.json",
        tracking=tracking_parent,
    output:
        profiles="results/shared/inputs-{digest}/profiles/profiles_5min.parquet",
    log:
        "results/shared/inputs-{digest}/logs/build_profiles.log",
    benchmark:
        "results/shared/inputs-{digest}/benchmarks/build_profiles.tsv"
    params:
        period=config_section("period"),
        profiles=config_section("profiles"),
        n_panels=config_section("pv", "n_panels"),
        n_dg=dg_count,
        seed=config_section("seed"),
    message:
        "Validating the hourly profiles and interpolating them to {params.period[step_minutes]} minutes (inputs {wildcards.digest})"
    script:
        "../scripts/build_profiles.py"


rule build_network:
    input:
        unpack(network_source_files),
        tracking=tracking_parent,
    output:
        network="results/shared/inputs-{digest}/network/network.json",
    log:
        "results/shared/inputs-{digest}/logs/build_network.log",
    benchmark:
        "results/shared/inputs-{digest}/benchmarks/build_network.tsv"
    params:
        model=microgrid_params,
    message:
        "Building the islanded network in per unit (inputs {wildcards.digest})"
    script:
        "../scripts/build_network.py"


localrules:
    link_shared_inputs,


rule link_shared_inputs:
    input:
        unpack(shared_input_files),
    output:
        pv_fit="results/{run}/pv/pv_fit.json",
        profiles="results/{run}/profiles/profiles_5min.parquet",
        network="results/{run}/network/network.json",
    log:
        "results/{run}/logs/link_shared_inputs.log",
    benchmark:
        "results/{run}/benchmarks/link_shared_inputs.tsv"
    message:
        "Linking the shared inputs into scenario {wildcards.run}"
    script:
        "../scripts/link_shared_inputs.py"
