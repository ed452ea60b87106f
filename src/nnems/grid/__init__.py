"""The islanded microgrid: its network, DGs, droop, batteries and loads described once
(:mod:`nnems.grid.microgrid`), and its exact steady state, the droop power flow
(docs/model/network.md, docs/model/droop_power_flow.md, docs/model/battery.md)."""
