# Run the paper scenario and the two example sweeps:
#   snakemake -c2 compare --configfile config/run_sweeps.yaml
run:
  names: [paper]
  scenarios_file: config/scenarios.yaml
  sweeps: [config/sweeps/sharing_capacity.yaml, config/sweeps/pv_spread.yaml]
