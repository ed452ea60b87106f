# Named scenarios: each maps to overrides of config.yaml (deep-merged), selected by
# run.names. Outputs go to results/{name}/, each scenario is its own MLflow parent run.
# "paper" is the default configuration itself and needs no overrides.
paper: {}
