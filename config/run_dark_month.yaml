# The previous default month (config/scenarios.yaml, dark_month):
#   snakemake -c2 all --configfile config/run_dark_month.yaml
run:
  names: [dark_month]
  scenarios_file: config/scenarios.yaml
  sweeps: []
