# The second feeder (config/scenarios.yaml, kerber_landnetz):
#   snakemake -c2 all --configfile config/run_kerber.yaml
run:
  names: [kerber_landnetz]
  scenarios_file: config/scenarios.yaml
  sweeps: []
