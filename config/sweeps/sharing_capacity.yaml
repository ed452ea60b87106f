# The trade-off the paper names: the power-sharing limit epsilon against SoC balancing, for a
# battery of half and of the full capacity. OPF at K = 20 only.
name: sharing_capacity
base:
  stages: [inputs, opf]
  opf: {fn_band: {steps: [20]}, imbalance: {steps: []}}
  figures: {opf_steps: [20]}
grid:
  opf.sharing_error_max_pct: [20, 60]
  battery.capacity_ah: [2250, 4500]
