# Stage 5: the learned EMS. One job per K and formulation trains every (hidden, seed)
# variant; the ablation table, the best decentralised model, the closed-loop fixed point.


rule train_models:
    message:
        "Training the {wildcards.formulation} NN-EMS variants on K={wildcards.steps} ({wildcards.run})"
    params:
        learning=learning_params,
        model=learning_model_params,
        formulation=formulation_definition,
    input:
        unpack(training_data),
        network="results/{run}/network/network.json",
        tracking=tracking_parent,
    output:
        models=variant_files("model.pt"),
        metrics=variant_files("metrics.json"),
        cards=variant_files("model_card.md"),
        table="results/{run}/models/ablation/{formulation}_K{steps}.csv",
    log:
        "results/{run}/logs/train_models/{formulation}_K{steps}.log",
    benchmark:
        "results/{run}/benchmarks/train_models/{formulation}_K{steps}.tsv"
    threads: 1
    resources:
        mem_mb=1500,
    script:
        "../scripts/train_models.py"


rule assemble_ablation:
    message:
        "Collecting the NN-EMS ablation table ({wildcards.run})"
    input:
        tables=ablation_tables,
        tracking=tracking_parent,
    output:
        ablation="results/{run}/models/ablation.csv",
    log:
        "results/{run}/logs/assemble_ablation.log",
    benchmark:
        "results/{run}/benchmarks/assemble_ablation.tsv"
    script:
        "../scripts/assemble_ablation.py"


rule select_best_decentral:
    message:
        "Keeping the best decentralised NN-EMS through the physics ({wildcards.run})"
    params:
        steps=best_decentral_steps,
    input:
        ablation="results/{run}/models/ablation.csv",
        models=best_decentral_candidates,
        tracking=tracking_parent,
    output:
        model="results/{run}/models/best_decentral/model.pt",
        card="results/{run}/models/best_decentral/model_card.md",
        selection="results/{run}/models/best_decentral/selection.json",
    log:
        "results/{run}/logs/select_best_decentral.log",
    benchmark:
        "results/{run}/benchmarks/select_best_decentral.tsv"
    script:
        "../scripts/select_best_decentral.py"


rule find_fixed_point:
    message:
        "Iterating the closed loop f -> NN -> f_n -> f of the K={wildcards.steps} central model ({wildcards.run})"
    params:
        variants=fixed_point_variants,
        learning=fixed_point_learning_params,
        model=learning_model_params,
        ems=simulation_section("controllers", "ems"),
        cases=case_specs,
    input:
        unpack(fixed_point_inputs),
        network="results/{run}/network/network.json",
        tracking=tracking_parent,
    output:
        fixed_point="results/{run}/models/fixed_point_K{steps}.json",
    log:
        "results/{run}/logs/find_fixed_point/K{steps}.log",
    benchmark:
        "results/{run}/benchmarks/find_fixed_point/K{steps}.tsv"
    script:
        "../scripts/find_fixed_point.py"


rule plot_ablation_k:
    message:
        "Plotting the NN-EMS ablation over K ({wildcards.run})"
    params:
        hidden=paper_hidden,
    input:
        ablation="results/{run}/models/ablation.csv",
        tracking=tracking_parent,
    output:
        figure=report(
            "results/{run}/figures/fig_ablation_K.png",
            caption="../report/fig_ablation_K.rst",
            category="Learning",
        ),
    log:
        "results/{run}/logs/plot_ablation_k.log",
    benchmark:
        "results/{run}/benchmarks/plot_ablation_k.tsv"
    script:
        "../scripts/plot_ablation_k.py"


rule plot_ablation_hidden:
    message:
        "Plotting the NN-EMS ablation over the hidden size ({wildcards.run})"
    params:
        steps=paper_steps,
    input:
        ablation="results/{run}/models/ablation.csv",
        tracking=tracking_parent,
    output:
        figure=report(
            "results/{run}/figures/fig_ablation_hidden.png",
            caption="../report/fig_ablation_hidden.rst",
            category="Learning",
        ),
    log:
        "results/{run}/logs/plot_ablation_hidden.log",
    benchmark:
        "results/{run}/benchmarks/plot_ablation_hidden.tsv"
    script:
        "../scripts/plot_ablation_hidden.py"


rule certify_loop_gain:
    message:
        "Bounding the loop gain of the central networks over their whole input box, K={wildcards.steps} ({wildcards.run})"
    params:
        variants=fixed_point_variants,
        learning=certify_learning_params,
        model=learning_model_params,
        soc_deviation_pp=config_section("opf", "imbalance", "envelope", "soc_deviation_pp"),
        load_pu=config_section("opf", "envelope", "load_pu"),
    input:
        unpack(certificate_inputs),
        network="results/{run}/network/network.json",
        tracking=tracking_parent,
    output:
        summary="results/{run}/models/loop_certificates_K{steps}.json",
        cells="results/{run}/models/loop_certificates_K{steps}.parquet",
        figure=report(
            "results/{run}/figures/fig_loop_certificate_K{steps}.png",
            caption="../report/fig_loop_certificate.rst",
            category="Learned EMS",
        ),
    log:
        "results/{run}/logs/certify_loop_gain/K{steps}.log",
    benchmark:
        "results/{run}/benchmarks/certify_loop_gain/K{steps}.tsv"
    script:
        "../scripts/certify_loop_gain.py"
