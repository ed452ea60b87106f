# nnems default configuration.
#
# Every physical default of the model (docs/model/) lives here, by section, with its unit in the
# key name or the comment. The file is validated when the Snakefile is parsed
# (workflow/schemas/config.schema.yaml plus the cross-field checks in src/nnems/pipeline/config.py):
# an unknown key, a wrong type or an impossible value stops the run and names the key.
# A change of default is documented in README.md with its reason.

# --- Scenarios --------------------------------------------------------------------------
run:
  # Scenarios to build; each writes under results/{run}/ and is one MLflow parent run.
  names: [paper]
  # Named overrides of this file, one mapping per scenario ("paper" needs none).
  scenarios_file: config/scenarios.yaml
  # Sweep files (config/sweeps/*.yaml): each expands a grid into scenarios that are built
  # beside run.names, e.g. `snakemake -c2 compare --configfile config/run_sweeps.yaml`.
  sweeps: []
  # The number of scenarios and an estimate of the jobs are logged when the workflow is
  # parsed; above this many scenarios (run.names plus every sweep point) a warning is added.
  sweep_warn_scenarios: 50
  # Consecutive days per OPF job (each solved from its assumed start): a job's start-up
  # (interpreter, imports, the step model's compilation) costs as much as 5-10 days'
  # solving, so 16 gives two jobs a K for a month. The labels do not depend on it; 1 gives
  # a job per day, for a cluster with more cores than band counts.
  opf_days_per_job: 16

# Stages built for a scenario (a sweep usually stops after the OPF).
stages: [inputs, opf, learning, simulation]

# --- Experiment tracking ------------------------------------------------------------------
tracking:
  enabled: true
  # Embedded SQLite store; the environment variable MLFLOW_TRACKING_URI overrides it.
  tracking_uri: sqlite:///results/mlflow/mlflow.db
  artifact_root: results/mlflow/artifacts
  experiment: nnems
  # What to do when the tracking store cannot be reached, checked before any job starts and
  # again by every job: "error" stops (naming the store and the problem); "warn" logs a
  # warning and the job runs untracked, writing its files as usual.
  on_unreachable: error
  # One process (the tracking relay) holds the MLflow client for every job of an invocation,
  # so that a job does not import MLflow (about 2 s of its start); false: each job opens its
  # own client. What is logged is the same.
  relay: true

# Seed of the per-DG irradiance gains. (The splits and network weights use learning.seeds,
# the envelope opf.envelope.seed, HiGHS opf.solver.random_seed.)
seed: 20200501

# --- Per-unit bases (docs/model/bases.md) ---------------------------------------------
bases:
  s_base_kva: 100.0
  v_base_v: 400.0 # line-to-line RMS
  f_base_hz: 50.0

# --- Period and input profiles -----------------------------------------------------------
period:
  start: "2020-05-01T00:00:00+00:00" # first 5-minute step, UTC
  end: "2020-06-01T00:00:00+00:00" # exclusive: May 2020 = 31 x 288 = 8928 steps
  step_minutes: 5

profiles:
  irradiance:
    path: data/raw/irradiance_trondheim_2020-05.csv
    format: plain # plain | pvgis
    timezone: null # IANA name for naive local timestamps, null when the file has offsets
  load:
    path: data/raw/load_trondheim_2020-05.csv
    format: plain # plain | entsoe
    timezone: null
    # Linear map of the period's minimum and peak to these p.u. of the rated total load
    # (the paper: 0.85 and 1.5); null keeps a profile that is already in p.u.
    rescale_pu: [0.85, 1.5]
  # Gaps up to this length are filled by linear interpolation and reported; longer ones stop.
  max_gap_hours: 3
  # Plausibility of each raw series over the period, before any rescaling (one mistyped
  # hour would otherwise rescale the whole load); a finding stops the job naming the file,
  # the time and the value (nnems.data.profiles.check_plausibility). Constant series always stop.
  plausibility:
    # Robust outlier test: a value this many robust deviations (1.4826 MAD) from the centre
    # stops. Load: median of all hours, both sides. Irradiance: median of the daily peaks,
    # upper side only (night zeros would make the MAD tiny); more room, as overcast and clear
    # days mix. Shipped data: at most 2.3 (load) and 2.9 (irradiance).
    max_robust_deviations:
      irradiance: 15.0
      load: 10.0
    # Irradiance [W/m2] whose highest hour in the period stays below this looks like kW/m2.
    irradiance_min_peak_w_m2: 10.0
    # A load in pu whose median lies outside this range looks like W, kW or MW.
    load_pu_median_range: [0.05, 5.0]
    # Profiles used despite findings, on purpose (e.g. [irradiance] for a polar-night month):
    # each finding is logged as a warning and tracked (MLflow tag implausible_accepted).
    accept: [] # [] | [irradiance] | [load] | [irradiance, load]
  # Unequal irradiation: Irr_i = Irr * g_i, g_i uniform in [low, high], one draw per DG and
  # per hourly sample, before the interpolation to 5 minutes (docs/model/pv.md).
  gains:
    low: 1.0
    high: 1.14

# --- PV array (docs/model/pv.md) -------------------------------------------------------------
pv:
  table: data/raw/pv_panel_spr305e.csv # the paper's 41-point Irr vs P_panel table
  n_panels: 232 # 8 x 29 panels per DG, about 70 kWp
  cec_module: SunPower_SPR_305E_WHT_D # pvlib CEC entry of the same module (cross-check)
  cec_cell_temperature_c: 25.0

# --- Network: modified CIGRE LV residential feeder, islanded (docs/model/network.md) --------
network:
  # cigre_lv_residential: the paper's feeder, buses by the paper's numbers 1..18 (R1..R18 of
  # pandapower's CIGRE LV benchmark). pandapower_json: any radial network written by
  # pandapower.to_json (pandapower_json: its path), islanded at dg_buses, buses by
  # pandapower's index (int) or name (str); loads null takes the network's own loads.
  source: cigre_lv_residential
  pandapower_json: null
  # Rated loads at profile value 1.0; one profile scales all of them together.
  loads:
    - {bus: 11, p_kw: 1.62, q_kvar: 1.00}
    - {bus: 15, p_kw: 16.15, q_kvar: 10.01}
    - {bus: 16, p_kw: 6.52, q_kvar: 4.04}
    - {bus: 17, p_kw: 1.62, q_kvar: 1.00}
    - {bus: 18, p_kw: 7.08, q_kvar: 4.39}
  dg_buses: [1, 14, 18]
  # Rating of each DG's inverter [kVA], one value or one per DG: the droop slopes scale as
  # m_p,i = m_p S_ref / S_i (droop.rating_ref_kva) and power is shared in proportion.
  dg_rating_kva: 100.0 # equal ratings (the paper)
  # Exponential load model P = P0 V^a_p (1 + k_pf (f - 1)); zeros give constant power.
  load_model:
    a_p: 0.0
    a_q: 0.0
    k_pf: 0.0
    k_qf: 0.0

# --- Droop control (the paper's parameter table) -------------------------------------------
droop:
  m_p_rad_s_per_kw: 0.005 # = 1.5915e-3 p.u.
  n_q_v_per_kvar: 0.1 # = 0.025 p.u.
  v_n_pu: 1.0
  rating_ref_kva: 100.0 # the DG rating the slopes above are for

# --- Exact droop power flow (Newton) ---------------------------------------------------------
power_flow:
  tolerance_pu: 1.0e-10
  max_iterations: 20

# --- Battery (docs/model/battery.md) ---------------------------------------------------------
battery:
  v_bat_v: 550.0
  # Per-DG keys (v_bat_v, capacity_ah, soc_initial_pct, p_max_kw): one value for every DG or
  # a list of one value per DG.
  capacity_ah: 4500.0 # the paper's commented-out value
  # The paper does not state it: the middle of the SoC range (as opf.envelope.soc_pct and the
  # SoC droop's reference). docs/stages/inputs.md says why not 80 % any more.
  soc_initial_pct: 50.0
  soc_min_pct: 10.0
  soc_max_pct: 90.0
  dsoc_max_pct: 10.0 # pairwise |SoC_i - SoC_j| limit
  eta_charge: 0.95 # 1.0 with eta_discharge 1.0 recovers the paper's lossless equation
  eta_discharge: 0.95
  p_max_kw: 100.0 # converter rating; also the big-M of the charge/discharge binary

# --- The MILP OPF, one per 5-minute step (docs/model/opf.md) -----------------------------
opf:
  f_min_pu: 0.98 # +-2 %, EN 50160 for islanded systems (the paper's table says 0.95..1.0)
  f_max_pu: 1.02
  v_min_pu: 0.95
  v_max_pu: 1.0
  sharing_error_max_pct: 60.0 # epsilon: |P_inv_i - P_avg| / P_avg
  loss_max_frac_rated_load: 0.10 # P_loss <= 10 % of the total rated load
  fn_band:
    low_pu: 0.99
    high_pu: 1.01
    steps: [1, 5, 10, 20, 40] # K, one dataset each; K = 1 is the paper's fixed-bounds run
    higher_load_lower_band: true # false: the paper's prose (higher load, higher band)
  penalties:
    curtailment_per_kw: 1.0 # in objective units: % SoC difference per kW
    shedding_per_kw: 100.0
    # Slacks of the limits that can leave a step unsolvable from an unequal start, flagged:
    # the pairwise SoC limit battery.dsoc_max_pct (per % beyond it) and the sharing limit
    # (per kW beyond it). Sharing gives way before load is shed (10 < 100); the pairwise
    # limit holds whenever it can (100 against the balancing term's 1 per %).
    soc_limit_excess_per_pct: 100.0
    sharing_excess_per_kw: 10.0
  # Once the SoCs are equal the f_n level is free; a small secondary term picks one label.
  # band_centre: |mean(f_n) - band centre| (per mille); power_sharing: sum |P_inv - P_avg|
  # [kW]; none: the solver's arbitrary vertex (the paper's behaviour).
  tie_break:
    kind: band_centre
    weight: 1.0e-3
  # Successive linearisation: the MILP's network model is re-expanded at the exact droop
  # power flow of its own label until the two agree to these tolerances.
  linearisation:
    max_iterations: 6
    tol_f_pu: 1.0e-8
    tol_p_kw: 1.0e-4
  solver: # HiGHS; threads come from the rule's threads
    # highs: the compiled step on one persistent HiGHS instance, warm-started, the MILP as the
    # best of its 2^N_DG charge/discharge patterns (nnems.opf.highs_model); cvxpy: cvxpy's
    # problem.solve at every step with HiGHS's branch and bound (the reference formulation).
    backend: highs
    random_seed: 0
    mip_rel_gap: 1.0e-6
    mip_abs_gap: 1.0e-9
    time_limit_s: 10.0
  days:
    # A day solved from an assumed start is kept, shifted, when the true start differs by a
    # common SoC offset only (deviation mismatch below this) and no SoC limit is near.
    start_deviation_tol_pct: 1.0e-9
    soc_limit_margin_pct: 1.0
    # Loss estimate of the aggregate-energy pre-pass that assumes each day's start [-].
    prepass_loss_frac: 0.004
  # Acceptance of the labels against the exact droop power flow (reported, not enforced).
  label_check:
    p_inv_tol_kw: 0.05
    f_tol_pu: 1.0e-6
  # Labels over the operating envelope (nnems.opf.envelope), added to the month's for
  # training (learning.envelope): the month never pairs 40 kW of PV per DG with 1 p.u. of load
  # (the paper's charging case) and never exceeds 1.5 p.u. (its discharging case runs at 1.66).
  # A Latin hypercube over the common irradiance, the per-DG gains (profiles.gains) and the
  # load; one step OPF per point from equal SoC. load_pu is a design range of the network
  # (half to twice the rated load), not fitted to the cases; irradiance_max_w_m2 null: the
  # month's peak per-DG irradiance over gains.high. samples: 0 switches the envelope off.
  envelope:
    samples: 4096
    seed: 0
    load_pu: [0.5, 2.0]
    irradiance_max_w_m2: null
    soc_pct: 50.0
  # Labels with imbalance (nnems.opf.imbalance) for the SoC-aware formulations, built at the K
  # in steps only: the month's first `days` days from each of `starts` (one SoC per DG [%]),
  # and an envelope like the one above with each DG's SoC deviation from the mean drawn up
  # to +-soc_deviation_pp as well (pairwise up to twice that, beyond battery.dsoc_max_pct).
  # The study solves every start again under other physics, to report what the voltage
  # ceiling and unequal capacities cost in rebalancing time (spread below
  # rebalancing_threshold_pp). From [80, 70, 75] the fullest battery reaches 90 % on the first
  # bright day, so the SoC limit does part of the balancing; [55, 45, 50] stays clear of both.
  imbalance:
    steps: [20]
    starts: [[80.0, 70.0, 75.0], [55.0, 45.0, 50.0]]
    days: 3
    rebalancing_threshold_pp: 1.0
    envelope:
      samples: 4096
      seed: 1
      soc_deviation_pp: 8.0
    # Labels at small SoC deviations: the SoC-deviation envelope's box again, each point's
    # deviation scale drawn log-uniformly from soc_deviation_min_pp up to
    # envelope.soc_deviation_pp (the uniform draws above leave pairwise deviations below
    # 0.1 pp nearly unsampled, and there a step OPF's label still spreads the DGs' powers in
    # proportion to the deviation). For learning.small_deviation_formulations; samples: 0 none.
    small_deviations:
      samples: 4096
      seed: 2
      soc_deviation_min_pp: 0.001
    study:
      v_max_pu: [1.0, 1.01, 1.05]
      capacity_ah: [[4000.0, 4500.0, 5000.0]]

# --- Figures -------------------------------------------------------------------------------
figures:
  # Band counts K whose OPF figures are drawn (month, f vs P_inv, f_n surface).
  opf_steps: [1, 20]

# --- The learned EMS: training, ablation, evaluation through the physics (issue 4) ---------
learning:
  # Formulations trained for every K of opf.fn_band.steps; each names its variants
  # {formulation}_K{K}_h{hidden}_s{seed}. central / decentral learn f_n (the paper);
  # "-pset" learns the droop power set-point (f_n - f) / m_p [kW] and converts back. The
  # SoC-aware ones (nnems.learning.formulations), at the K of opf.imbalance.steps only and on
  # the labels with imbalance too: central-soc (P_pv_i, f, SoC_dev_i), central-load (P_pv_i,
  # P_load, fn_lower, SoC_dev_i: the measured load and its f_n band in place of f, so no
  # input passes back through the network's own output) and decentral-soc (per DG P_pv_i,
  # SoC_dev_i, the mean SoC broadcast; it learns the battery's share beyond its rated part of
  # the batteries' total and feeds P_pv forward, so every battery takes its rated share
  # whatever the PV; decentral-soc-fn, its form learned as f_n from P_pv_i, f, SoC_dev_i, is
  # not trained by default).
  formulations: [central, decentral, decentral-pset, central-soc, central-load, decentral-soc]
  # The ablation grid; it is shared by all scenarios (it names the rules' outputs).
  hidden: [5, 10, 20]
  seeds: [0, 1, 2]
  optimiser: lm # lm (the paper: Levenberg-Marquardt) | adam
  max_epochs: 100 # LM epochs at most (MATLAB's default is 1000; early stopping ends most)
  max_fail: 6 # validation checks (MATLAB's max_fail); LM only (Adam has its own, longer)
  split: [0.8, 0.1, 0.1] # random train / validation / test (the paper)
  # Train on the month and the operating envelope (opf.envelope); false: the month only
  # (the paper). The split is drawn over all kept rows; metrics are reported for both parts.
  envelope: true
  # Rows left out of training and evaluation (counted in every model card): a step with
  # load shedding or PV curtailment obeys a different droop relation (unserved load or
  # unused PV is not an input of the network). Above this many kW a slack counts as used.
  exclude:
    shedding: true
    curtailment: true
    slack_tol_kw: 1.0e-6
  baselines: [linear, knn5]
  # Evaluation through the exact droop power flow: violations of the V band, f band and
  # power-sharing limit are counted above eps, 10 eps and 100 eps.
  physics:
    eps_v_pu: 1.0e-6
    eps_f_pu: 1.0e-6
    eps_sharing_pct: 1.0e-3
    # Below this mean inverter power [kW] the sharing error is undefined (not counted).
    sharing_min_p_avg_kw: 0.1
  # The paper's network (K = 20, 10 neurons) and the closed-loop fixed-point check.
  paper_variant:
    K: 20
    hidden: 10
    seed: 0
  # Its loop iterated at every month test row from three disturbances (the band centre, the
  # neighbouring band, each case's fixed f_n); the loop gain also at every envelope row's
  # label. The same for these central formulations at the paper variant's K, size and seed.
  fixed_point:
    tol_pu: 1.0e-9
    max_iter: 50
    fd_step_pu: 1.0e-6
    formulations: [central-soc, central-load]
  # The best decentralised variant (smallest mean P_bat error through the physics) is
  # chosen among the decentralised formulations at this K and kept as best_decentral.
  best_decentral_K: 20
  # The SoC-aware formulations that train on opf.imbalance.small_deviations' labels as well:
  # central-soc (the droop set-point) and decentral-soc (the battery share), whose outputs
  # carry the proportional part's kW at order one; the formulations learned as f_n fitted
  # equal SoCs worse with them (docs/stages/learning.md, "Labels at small deviations").
  # Without them decentral-soc held SoC deviations of about 0.1 pp it had never seen.
  small_deviation_formulations: [central-soc, decentral-soc]

# --- Closed-loop simulation (issue 5): the paper's 40 s cases and the month in closed loop --
simulation:
  # Reduced-order phasor model of the droop inverters (nnems.closed_loop.dynamics.SimulationParameters,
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
  # The paper's cases (docs/model/closed_loop.md). capacity_ah: the paper does not
  # state its Simulink batteries' capacity; 5 Ah (2.75 kWh) makes SoC_dif move visibly in
  # 40 s as in its figures (4500 Ah would move it 900 times slower; nnems.closed_loop.dynamics).
  # Events: irradiation {t_s, dg, irr_w_m2}; load {t_s, bus, p_kw, q_kvar} (added on the
  # paper's bus); enable {t_s} (the controller takes over from the fixed droop f_n_pu).
  # controllers: which controllers run the case; ems: the one drawn dotted in its figure.
  cases:
    charging:
      duration_s: 40.0
      irr_w_m2: 600.0 # one value for every DG, or one per DG
      load_scale: 1.0
      soc_pct: 14.0
      f_n_pu: 1.005 # 50.25 Hz
      capacity_ah: 5.0
      events:
        - {kind: irradiation, t_s: 4.0, dg: 1, irr_w_m2: 575.0}
        - {kind: irradiation, t_s: 4.0, dg: 2, irr_w_m2: 600.0}
        - {kind: irradiation, t_s: 4.0, dg: 3, irr_w_m2: 550.0}
        - {kind: enable, t_s: 6.0}
      controllers: [fixed_droop, nn_central, nn_decentral, nn_decentral_best, nn_central_soc,
                    nn_central_load, nn_decentral_soc, soc_adaptive_droop, pv_feedforward_droop,
                    opf]
      ems: nn_central
    charging_imbalanced: # the charging case from unequal SoCs: does SoC_dif fall toward zero?
      duration_s: 40.0
      irr_w_m2: 600.0
      load_scale: 1.0
      soc_pct: [14.0, 12.0, 16.0]
      f_n_pu: 1.005
      capacity_ah: 5.0
      events:
        - {kind: irradiation, t_s: 4.0, dg: 1, irr_w_m2: 575.0}
        - {kind: irradiation, t_s: 4.0, dg: 2, irr_w_m2: 600.0}
        - {kind: irradiation, t_s: 4.0, dg: 3, irr_w_m2: 550.0}
        - {kind: enable, t_s: 6.0}
      controllers: [fixed_droop, nn_central, nn_central_soc, nn_central_load, nn_decentral_soc,
                    soc_adaptive_droop, pv_feedforward_droop, opf]
      ems: nn_central_soc
    discharging:
      duration_s: 40.0
      irr_w_m2: 150.0
      load_scale: 1.66 # outside the training range (the paper)
      soc_pct: 31.0
      f_n_pu: 0.9876 # 49.38 Hz
      capacity_ah: 5.0
      events:
        - {kind: irradiation, t_s: 4.0, dg: 1, irr_w_m2: 150.0}
        - {kind: irradiation, t_s: 4.0, dg: 2, irr_w_m2: 140.0}
        - {kind: irradiation, t_s: 4.0, dg: 3, irr_w_m2: 130.0}
        - {kind: enable, t_s: 6.0}
        - {kind: load, t_s: 30.0, bus: 15, p_kw: 5.0, q_kvar: 3.0}
      controllers: [fixed_droop, nn_central, nn_decentral, nn_decentral_best, nn_central_soc,
                    nn_central_load, nn_decentral_soc, soc_adaptive_droop, pv_feedforward_droop,
                    opf]
      ems: nn_central
    charging_decentralised: # the charging plant, run with the decentralised controllers
      duration_s: 40.0
      irr_w_m2: 600.0 # one value for every DG, or one per DG
      load_scale: 1.0
      soc_pct: 14.0
      f_n_pu: 1.005
      capacity_ah: 5.0
      events:
        - {kind: irradiation, t_s: 4.0, dg: 1, irr_w_m2: 575.0}
        - {kind: irradiation, t_s: 4.0, dg: 2, irr_w_m2: 600.0}
        - {kind: irradiation, t_s: 4.0, dg: 3, irr_w_m2: 550.0}
        - {kind: enable, t_s: 6.0}
      controllers: [fixed_droop, nn_decentral, nn_decentral_best, nn_decentral_soc]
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
      nn_central_soc: central-soc_K20_h10_s0
      nn_central_load: central-load_K20_h10_s0
      nn_decentral_soc: decentral-soc_K20_h10_s0
    # Lu et al. (2015) double-quadrant SoC droop, small-signal form (nnems.closed_loop.controllers):
    # f_n = f_n0 + k (SoC - SoC_ref), clipped. In the cases f_n0 is the case's f_n_pu and
    # SoC_ref its initial mean SoC; in the month, month.fixed_droop_f_n_pu and soc_ref_pct.
    # 1e-4 p.u./% moves 6.3 kW per % of SoC difference (time constant 16 s at 2.75 kWh,
    # 3.9 h at 2475 kWh).
    soc_adaptive_droop:
      k_soc_pu_per_pct: 1.0e-4
      f_n_min_pu: 0.98
      f_n_max_pu: 1.02
    # Communication-free droop with each DG's PV power fed forward, decentral-soc's structure
    # without its learned share (nnems.closed_loop.controllers.PvFeedforwardDroop):
    # f_n_i = f_ref + m_p,i P_pv_i / S_base + k (SoC_i - SoC_ref), clipped; SoC_ref as the SoC
    # droop's. Every battery takes its rated part of the total whatever the PV; k rebalances.
    # 1e-5 p.u./% is the SoC droop's fastest gain within the limits (soc_droop_gain_study).
    pv_feedforward_droop:
      f_ref_pu: 1.0
      k_soc_pu_per_pct: 1.0e-5
      f_n_min_pu: 0.98
      f_n_max_pu: 1.02
    # The MILP step OPF (opf section) solved at each EMS sample, with the case's capacity and
    # T_s as its step: the reference. Its f_n band: K bands over opf.fn_band, the measured load
    # normalised by load_norm_pu (the training month's peak load, profiles.load.rescale_pu[1]).
    # Its curtailment and shedding are reported, not applied (the dynamic model has no
    # controllable loads). sample_period_s: its own T_s (and SoC horizon). The OPF does not
    # read f, so its set-points need no loop to settle; at the NN's 10 ms a 40 s case takes
    # 61-81 s of MILP steps (README, "Closed loop"), at 0.1 s it meets the 20 s budget.
    opf:
      steps: 20
      load_norm_pu: 1.5
      sample_period_s: 0.1
  # Balancing metrics of the cases (nnems.closed_loop.metrics.balancing_metrics), and the target.
  metrics:
    before_window_s: 1.0 # spread "before": [enable - 1 s, enable)
    settle_s: 5.0 # spread "after": from enable + 5 s to the load step or the end
    load_step_settle_s: 2.0 # after the load step: from t_ls + 2 s
    final_window_s: 1.0 # settled spread and the loop-convergence check: the last second
    loop_tol_pu: 1.0e-6 # converged: f_n moved by at most this over the final window
    target_reduction_pct: 90.0 # issue 5: >= 90 % less P_bat spread than fixed droop
  # The month in closed loop (nnems.closed_loop.quasi_static): quasi-static, one exact droop power flow
  # per step, from battery.soc_initial_pct with battery.capacity_ah and the efficiencies.
  month:
    step_minutes: 5 # 5 (the profiles) or 1 (profiles interpolated linearly)
    controllers: [fixed_droop, nn_central, nn_decentral_best, nn_central_soc, nn_central_load,
                  nn_decentral_soc, soc_adaptive_droop, pv_feedforward_droop, opf]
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
    # Target of every controller's SoC spread: within this of the OPF's at all times [pp].
    drift_target_pp: 1.0
    # The month again from other starting SoCs, name: one SoC per DG [%]; every controller
    # above drives each, summarised apart (results/{run}/sim/month/start-{name}/). The
    # rebalancing time is when the SoC spread first falls below rebalancing_threshold_pp.
    starts:
      imbalanced: [80.0, 70.0, 75.0]
      centred: [55.0, 45.0, 50.0]
    rebalancing_threshold_pp: 1.0
  # The SoC-adaptive droop at other gains (nnems.closed_loop.soc_droop_gain): the month from
  # every start of month.starts at each gain, to find how fast a communication-free droop
  # rebalances while it keeps the limits the OPF keeps. A month keeps them when its largest
  # voltage stays within v_excess_tol_pu of opf.v_max_pu and at most sharing_beyond_steps_max
  # steps exceed opf.sharing_error_max_pct; the same test judges every controller's months
  # from those starts (sim/soc_droop_gain_study.json, the comparison's <start>_within_limits),
  # and the gain that rebalances fastest within them is the comparison's last row.
  soc_droop_gain_study:
    k_soc_pu_per_pct: [1.0e-4, 3.0e-5, 2.0e-5, 1.5e-5, 1.2e-5, 1.0e-5, 3.0e-6, 1.0e-6]
    limits:
      v_excess_tol_pu: 5.0e-4
      sharing_beyond_steps_max: 0
