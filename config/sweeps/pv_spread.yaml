# How unequal irradiation drives the balancing effort: the range of the per-DG gains, from
# nearly equal PV (1.00..1.02) to twice the paper's spread (1.00..1.28). OPF at K = 20 only.
name: pv_spread
base:
  stages: [inputs, opf]
  opf: {fn_band: {steps: [20]}, imbalance: {steps: []}}
  figures: {opf_steps: [20]}
grid:
  profiles.gains:
    - {low: 1.0, high: 1.02}
    - {low: 1.0, high: 1.14}
    - {low: 1.0, high: 1.28}
