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
    # No params: a changed tracking section must not rerun this rule (its dependents read
    # its output as an ancient input; see common.smk, _check_parent_runs). The script reads the
    # scenario's tracking settings from the configuration.
    message:
        "Opening the MLflow parent run of scenario {wildcards.run}"
    script:
        "../scripts/start_tracking.py"
