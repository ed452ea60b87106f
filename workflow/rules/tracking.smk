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


# The tracking relay (nnems.pipeline.tracking_relay): one process holds the MLflow client for
# every job of this invocation, so that a job does not import MLflow (about 2 s of its start).
# Started when the jobs start (not for a dry run), stopped when they end; a job that cannot
# reach it (another host, --no-hooks) opens its own client.


def _relay_stores():
    """The stores of the scenarios tracked through the relay: a relay is wanted when there is
    one, and it opens them while the first jobs start (they would otherwise wait for MLflow's
    import and the store's first client, 2.8 s)."""
    from nnems.pipeline.tracking import TrackingSettings

    settings = [TrackingSettings.from_config(cfg["tracking"]) for cfg in SCENARIOS.values()]
    return [s.resolved_uri for s in settings if s.enabled and s.relay]


onstart:
    relay_stores = _relay_stores()
    if relay_stores:
        from nnems.pipeline.tracking_relay import start as start_relay

        try:
            start_relay("results/mlflow/tracking_relay.log", warm_stores=relay_stores)
        except RuntimeError as error:
            # The relay only saves time: without it every job opens its own client.
            logger.warning(f"{error}; every job opens its own MLflow client")


onsuccess:
    from nnems.pipeline.tracking_relay import stop as stop_relay

    stop_relay()


onerror:
    from nnems.pipeline.tracking_relay import stop as stop_relay

    stop_relay()
