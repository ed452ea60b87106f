# The default month with batteries of a fifth of the capacity (small_battery), where the SoC
# limits bind on most days:
#   snakemake -c2 opf --configfile config/run_small_battery.yaml
run:
  names: [small_battery]
  scenarios_file: config/scenarios.yaml
  sweeps: []
