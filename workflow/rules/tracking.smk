# One MLflow parent run per scenario, created before any job that logs to it.


localrules:
    start_tracking,


rule start_tracking:
    output:
        parent="results/{run}/tracking/parent_run.json",
    log:
        "results/{run}/logs/start_tracking.log",
    benchmark:
        "results/{run}/benchmarks/start_tracking.tsv"
    params:
        # Only the tracking settings: the parent run is created once per scenario (its
        # children carry the hash of the configuration they ran with).
        tracking=config_section("tracking"),
    message:
        "Opening the MLflow parent run of scenario {wildcards.run}"
    script:
        "../scripts/start_tracking.py"
