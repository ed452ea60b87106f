# Two days of May and a small ablation: a whole scenario end to end in minutes (CI, trying a
# network). Combine with a run file, e.g.
#   snakemake -c2 all --configfile config/two_days.yaml config/run_kerber.yaml
period:
  start: "2020-05-01T00:00:00+00:00"
  end: "2020-05-03T00:00:00+00:00"
opf:
  fn_band: {steps: [20]}
  envelope: {samples: 256}
  imbalance:
    days: 2
    envelope: {samples: 256}
    small_deviations: {samples: 128}
figures: {opf_steps: [20]}
learning:
  formulations: [central, decentral, central-soc, central-load, decentral-soc]
  hidden: [10]
  seeds: [0]
