# Four DGs of unequal ratings and batteries on the paper's feeder (four_dg_unequal):
#   snakemake -c2 all --configfile config/run_four_dg.yaml
run:
  names: [four_dg_unequal]
  scenarios_file: config/scenarios.yaml
  sweeps: []
