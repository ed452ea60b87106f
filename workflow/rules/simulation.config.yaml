# --- Closed-loop simulation (issue 5): the paper's 40 s cases and the month in closed loop --
# To be merged into config.yaml by the lead; schema: workflow/schemas/simulation.schema.yaml.
simulation:
  # Reduced-order phasor model of the droop inverters (nnems.dynamics.SimulationParameters,
  # Pogaku, Prodanovic & Green 2007). Battery voltage and efficiencies come from `battery`,
  # droop and load model from `droop` and `network`, the PV line from the fitted pv_fit.json.
  dynamics:
    omega_c_rad_s: 31.41 # power-measurement low-pass cut-off; Pogaku et al. (2007), Table I
    tau_pv_s: 0.1 # PV following its MPPT power (not in the paper; a P&O MPPT + boost)
    dt_s: 1.0e-3 # fixed integration step [s]
    output_interval_s: 1.0e-2 # sample interval of the written traces [s]
    method: rk4 # rk4 | euler (euler: one network solve per step instead of four)
    network_tol_pu: 1.0e-11 # load-bus voltage fixed point, largest change [p.u.]
    network_max_iter: 60
    n_panels: 232 # panels per DG (pv.n_panels)
  # The paper's cases (MODEL.md "The paper's test cases"). capacity_ah: the paper does not
  # state its Simulink batteries' capacity; 5 Ah (2.75 kWh) makes SoC_dif move visibly in
  # 40 s as in its figures (4500 Ah would move it 1000 times slower; nnems.dynamics).
  # Events: irradiation {t_s, dg, irr_w_m2}; load {t_s, bus, p_kw, q_kvar} (added on the
  # paper's bus); enable {t_s} (the controller takes over from the fixed droop f_n_pu).
  # controllers: which controllers run the case; ems: the one drawn dotted in its figure.
  cases:
    charging:
      duration_s: 40.0
      irr_w_m2: [600.0, 600.0, 600.0]
      load_scale: 1.0
      soc_pct: [14.0, 14.0, 14.0]
      f_n_pu: 1.005 # 50.25 Hz
      capacity_ah: 5.0
      events:
        - {kind: irradiation, t_s: 4.0, dg: 1, irr_w_m2: 575.0}
        - {kind: irradiation, t_s: 4.0, dg: 2, irr_w_m2: 600.0}
        - {kind: irradiation, t_s: 4.0, dg: 3, irr_w_m2: 550.0}
        - {kind: enable, t_s: 6.0}
      controllers: [fixed_droop, nn_central, nn_decentral, nn_decentral_best, soc_adaptive_droop, opf]
      ems: nn_central
    discharging:
      duration_s: 40.0
      irr_w_m2: [150.0, 150.0, 150.0]
      load_scale: 1.66 # outside the training range (the paper)
      soc_pct: [31.0, 31.0, 31.0]
      f_n_pu: 0.9876 # 49.38 Hz
      capacity_ah: 5.0
      events:
        - {kind: irradiation, t_s: 4.0, dg: 1, irr_w_m2: 150.0}
        - {kind: irradiation, t_s: 4.0, dg: 2, irr_w_m2: 140.0}
        - {kind: irradiation, t_s: 4.0, dg: 3, irr_w_m2: 130.0}
        - {kind: enable, t_s: 6.0}
        - {kind: load, t_s: 30.0, bus: 15, p_kw: 5.0, q_kvar: 3.0}
      controllers: [fixed_droop, nn_central, nn_decentral, nn_decentral_best, soc_adaptive_droop, opf]
      ems: nn_central
    charging_decentralised: # the charging plant, run with the decentralised controllers
      duration_s: 40.0
      irr_w_m2: [600.0, 600.0, 600.0]
      load_scale: 1.0
      soc_pct: [14.0, 14.0, 14.0]
      f_n_pu: 1.005
      capacity_ah: 5.0
      events:
        - {kind: irradiation, t_s: 4.0, dg: 1, irr_w_m2: 575.0}
        - {kind: irradiation, t_s: 4.0, dg: 2, irr_w_m2: 600.0}
        - {kind: irradiation, t_s: 4.0, dg: 3, irr_w_m2: 550.0}
        - {kind: enable, t_s: 6.0}
      controllers: [fixed_droop, nn_decentral, nn_decentral_best]
      ems: nn_decentral
  controllers:
    # The EMS samples every T_s. The paper's NN "predicts instantaneously"; it states no
    # period. The loop f -> NN -> f_n -> f has a gain near 0.99 (its common mode passes
    # straight through the droop), so it settles in about 1 / (1 - gain) = 80 samples:
    # 0.8 s at 10 ms. The central EMS's set-points arrive delay_s later (communication);
    # the decentralised controllers are local (no delay), the OPF has the central delay.
    # The decentralised controllers read their own inverter's frequency, which follows their
    # own f_n at once (omega_i = f_n_i - m_p P_f_i): sampled at 10 ms that local loop is
    # unstable in the dynamic model; at 0.1 s the inverter has settled between samples.
    ems:
      sample_period_s: 0.01
      delay_s: 0.02
      decentral_sample_period_s: 0.1
    # The TorchScript models of the learning stage: results/{run}/models/{variant}/model.pt.
    models:
      nn_central: central_K20_h10_s0 # the paper's network
      nn_decentral: decentral_K20_h10_s0 # the paper's decentralised structure
      nn_decentral_best: best_decentral # the learning stage's best decentralised variant
    # Lu et al. (2015) double-quadrant SoC droop, small-signal form (nnems.controllers):
    # f_n = f_n0 + k (SoC - SoC_ref), clipped. In the cases f_n0 is the case's f_n_pu and
    # SoC_ref its initial mean SoC; in the month, month.fixed_droop_f_n_pu and soc_ref_pct.
    # 1e-4 p.u./% moves 6.3 kW per % of SoC difference (time constant 16 s at 2.75 kWh,
    # 3.9 h at 2475 kWh).
    soc_adaptive_droop:
      k_soc_pu_per_pct: 1.0e-4
      f_n_min_pu: 0.98
      f_n_max_pu: 1.02
    # The MILP step OPF (opf section) solved at each EMS sample, with the case's capacity and
    # T_s as its step: the reference. Its f_n band: K bands over opf.fn_band, the measured load
    # normalised by load_norm_pu (the training month's peak load, profiles.load.rescale_pu[1]).
    # Its curtailment and shedding are reported, not applied (the dynamic model has no
    # controllable loads).
    opf:
      steps: 20
      load_norm_pu: 1.5
  # Balancing metrics of the cases (nnems.sim_metrics.balancing_metrics), and the target.
  metrics:
    before_window_s: 1.0 # spread "before": [enable - 1 s, enable)
    settle_s: 5.0 # spread "after": from enable + 5 s to the load step or the end
    load_step_settle_s: 2.0 # after the load step: from t_ls + 2 s
    final_window_s: 1.0 # settled spread and the loop-convergence check: the last second
    loop_tol_pu: 1.0e-6 # converged: f_n moved by at most this over the final window
    target_reduction_pct: 90.0 # issue 5: >= 90 % less P_bat spread than fixed droop
  # The month in closed loop (nnems.quasi_static): quasi-static, one exact droop power flow
  # per step, from battery.soc_initial_pct with battery.capacity_ah and the efficiencies.
  month:
    step_minutes: 5 # 5 (the profiles) or 1 (profiles interpolated linearly)
    controllers: [fixed_droop, nn_central, nn_decentral_best, soc_adaptive_droop, opf]
    fixed_droop_f_n_pu: 1.0 # fixed droop set-point, also f_n0 of the SoC droop [p.u.]
    soc_ref_pct: 50.0 # SoC droop reference [%]
    opf_steps: 20 # K of the OPF controller's f_n bands (the month's own load maximum)
    # The EMS loop between profile steps (T_s from controllers.ems): fixed point of
    # f -> controller -> f_n -> f to tol_pu (Steffensen), the samples iterated directly
    # (at most max_iter) where the loop gain is >= 1; loop gain by central differences.
    fixed_point:
      tol_pu: 1.0e-9
      max_iter: 50
      fd_step_pu: 1.0e-6
    # Issue 5 target: the central NN-EMS's SoC spread within this of the OPF's at all times.
    drift_target_pp: 1.0
