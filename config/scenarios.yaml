# Named scenarios: each maps to overrides of config.yaml (deep-merged), selected by
# run.names. Outputs go to results/{name}/, each scenario is its own MLflow parent run.
# "paper" is the default configuration itself and needs no overrides. Lists (a case's events,
# say) replace the default's list whole.
paper: {}

# The stand-in month of earlier releases: Trondheim's clear sky times the May of NREL TMY3
# station Sand Point, Alaska (mean clear-sky index 0.44, 21.6 MWh of PV against 27.9 MWh of
# load). From 80 % the batteries reach their 10 % floor in the last third and the OPF sheds
# load: the scenario that exercises the SoC floor and shedding.
dark_month:
  profiles:
    irradiance:
      path: data/raw/irradiance_trondheim_2020-05_dark.csv
  battery:
    soc_initial_pct: 80.0

# The default month with batteries of a fifth of the capacity (900 Ah, 495 kWh each): a day's
# swing spans most of the SoC band, so the SoC limits bind on most days. The OPF's stress
# test for solving days apart (benchmarks/bench_opf_month.py --configfile
# config/run_small_battery.yaml --run small_battery).
small_battery:
  battery:
    capacity_ah: 900.0

# The paper's feeder with a fourth DG on bus 11 (the end of the lateral 3-11), of half the
# rating and with half the battery: unequal droop slopes (m_p,4 = 2 m_p), sharing by rating,
# a store that moves twice as fast. Run it with config/run_four_dg.yaml.
four_dg_unequal:
  network:
    dg_buses: [1, 14, 18, 11]
    dg_rating_kva: [100.0, 100.0, 100.0, 50.0]
  battery:
    capacity_ah: [4500.0, 4500.0, 4500.0, 2250.0]
  opf:
    imbalance:
      starts: [[80.0, 70.0, 75.0, 78.0], [55.0, 45.0, 50.0, 52.0]]
      study: {v_max_pu: [1.0, 1.05], capacity_ah: []}
  simulation:
    month:
      starts: {imbalanced: [80.0, 70.0, 75.0, 78.0], centred: [55.0, 45.0, 50.0, 52.0]}
    cases:
      charging:
        capacity_ah: [5.0, 5.0, 5.0, 2.5]
        events:
          - {kind: irradiation, t_s: 4.0, dg: 1, irr_w_m2: 575.0}
          - {kind: irradiation, t_s: 4.0, dg: 2, irr_w_m2: 600.0}
          - {kind: irradiation, t_s: 4.0, dg: 3, irr_w_m2: 550.0}
          - {kind: irradiation, t_s: 4.0, dg: 4, irr_w_m2: 560.0}
          - {kind: enable, t_s: 6.0}
      discharging:
        capacity_ah: [5.0, 5.0, 5.0, 2.5]
        events:
          - {kind: irradiation, t_s: 4.0, dg: 1, irr_w_m2: 150.0}
          - {kind: irradiation, t_s: 4.0, dg: 2, irr_w_m2: 140.0}
          - {kind: irradiation, t_s: 4.0, dg: 3, irr_w_m2: 130.0}
          - {kind: irradiation, t_s: 4.0, dg: 4, irr_w_m2: 135.0}
          - {kind: enable, t_s: 6.0}
          - {kind: load, t_s: 30.0, bus: 15, p_kw: 5.0, q_kvar: 3.0}
      charging_imbalanced:
        soc_pct: [14.0, 12.0, 16.0, 13.0]
        capacity_ah: [5.0, 5.0, 5.0, 2.5]
        events:
          - {kind: irradiation, t_s: 4.0, dg: 1, irr_w_m2: 575.0}
          - {kind: irradiation, t_s: 4.0, dg: 2, irr_w_m2: 600.0}
          - {kind: irradiation, t_s: 4.0, dg: 3, irr_w_m2: 550.0}
          - {kind: irradiation, t_s: 4.0, dg: 4, irr_w_m2: 560.0}
          - {kind: enable, t_s: 6.0}
      charging_decentralised:
        capacity_ah: [5.0, 5.0, 5.0, 2.5]
        events:
          - {kind: irradiation, t_s: 4.0, dg: 1, irr_w_m2: 575.0}
          - {kind: irradiation, t_s: 4.0, dg: 2, irr_w_m2: 600.0}
          - {kind: irradiation, t_s: 4.0, dg: 3, irr_w_m2: 550.0}
          - {kind: irradiation, t_s: 4.0, dg: 4, irr_w_m2: 560.0}
          - {kind: enable, t_s: 6.0}

# A second feeder: pandapower's Kerber Landnetz Kabel 1 (a rural cable network, 8 houses of
# 8 kW on two branches; data/raw/kerber_landnetz_kabel_1.json), islanded at four DGs: the
# former transformer's busbar, the middle and the end of the long branch, the end of the
# short one. Its own loads (64 kW rated, unity power factor). The DGs at the branch ends
# absorb reactive power under fixed droop, so their buses sit above V_n = 1.0 p.u. already:
# the paper's ceiling V_max = V_n leaves the OPF no room here, and 1.05 p.u. is used (inside
# EN 50160's +-10 %). Run it with config/run_kerber.yaml.
kerber_landnetz:
  network:
    source: pandapower_json
    pandapower_json: data/raw/kerber_landnetz_kabel_1.json
    loads: null
    dg_buses: [main_busbar, KV_1_4, loadbus_1_6, loadbus_2_2]
  opf:
    v_max_pu: 1.05
    imbalance:
      starts: [[80.0, 70.0, 75.0, 78.0], [55.0, 45.0, 50.0, 52.0]]
      study: {v_max_pu: [1.0, 1.05], capacity_ah: []}
  simulation:
    month:
      starts: {imbalanced: [80.0, 70.0, 75.0, 78.0], centred: [55.0, 45.0, 50.0, 52.0]}
    cases:
      charging:
        events:
          - {kind: irradiation, t_s: 4.0, dg: 1, irr_w_m2: 575.0}
          - {kind: irradiation, t_s: 4.0, dg: 2, irr_w_m2: 600.0}
          - {kind: irradiation, t_s: 4.0, dg: 3, irr_w_m2: 550.0}
          - {kind: irradiation, t_s: 4.0, dg: 4, irr_w_m2: 560.0}
          - {kind: enable, t_s: 6.0}
      discharging:
        events:
          - {kind: irradiation, t_s: 4.0, dg: 1, irr_w_m2: 150.0}
          - {kind: irradiation, t_s: 4.0, dg: 2, irr_w_m2: 140.0}
          - {kind: irradiation, t_s: 4.0, dg: 3, irr_w_m2: 130.0}
          - {kind: irradiation, t_s: 4.0, dg: 4, irr_w_m2: 135.0}
          - {kind: enable, t_s: 6.0}
          - {kind: load, t_s: 30.0, bus: loadbus_1_3, p_kw: 5.0, q_kvar: 3.0}
      charging_imbalanced:
        soc_pct: [14.0, 12.0, 16.0, 13.0]
        events:
          - {kind: irradiation, t_s: 4.0, dg: 1, irr_w_m2: 575.0}
          - {kind: irradiation, t_s: 4.0, dg: 2, irr_w_m2: 600.0}
          - {kind: irradiation, t_s: 4.0, dg: 3, irr_w_m2: 550.0}
          - {kind: irradiation, t_s: 4.0, dg: 4, irr_w_m2: 560.0}
          - {kind: enable, t_s: 6.0}
      charging_decentralised:
        events:
          - {kind: irradiation, t_s: 4.0, dg: 1, irr_w_m2: 575.0}
          - {kind: irradiation, t_s: 4.0, dg: 2, irr_w_m2: 600.0}
          - {kind: irradiation, t_s: 4.0, dg: 3, irr_w_m2: 550.0}
          - {kind: irradiation, t_s: 4.0, dg: 4, irr_w_m2: 560.0}
          - {kind: enable, t_s: 6.0}
