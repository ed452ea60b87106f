# JSON schema of config.yaml (and of each scenario after its overrides are merged).
# additionalProperties: false everywhere, so a misspelt key stops the run.
# Cross-field checks (f_min < f_max, ...) live in src/nnems/pipeline/config.py.
$schema: "https://json-schema.org/draft/2020-12/schema"
type: object
additionalProperties: false
required: [run, stages, tracking, seed, bases, period, profiles, pv, network, droop, power_flow, battery,
           opf, figures, learning, simulation]
$defs:
  positive:
    description: "A number above 0."
    type: number
    exclusiveMinimum: 0
  nonnegative:
    description: "A number of 0 or more."
    type: number
    minimum: 0
  fraction:
    description: "A number in [0, 1] [-]."
    type: number
    minimum: 0
    maximum: 1
  # One value for every DG, or a list of one value per DG (the length is checked against
  # network.dg_buses by the cross-field rules).
  per_dg_positive:
    description: "One value (above 0) for every DG, or a list of one value per DG
      (network.dg_buses, in that order)."
    oneOf:
      - {type: number, exclusiveMinimum: 0}
      - {type: array, minItems: 1, items: {type: number, exclusiveMinimum: 0}}
  controller_name:
    description: "A controller of nnems.closed_loop.registry: fixed_droop (constant f_n),
      nn_central (the paper's network), nn_decentral, nn_decentral_best, nn_central_soc and
      nn_central_load (central networks with SoC-deviation inputs; the second sees the load
      instead of f), nn_decentral_soc (local networks with the SoC deviation from a broadcast
      mean), soc_adaptive_droop (communication-free), pv_feedforward_droop (communication-free,
      each DG's PV power fed forward, decentral-soc's structure without the learned share), opf
      (the MILP step OPF, the reference).
      tests/test_registry.py holds this list equal to the registry."
    enum: [fixed_droop, nn_central, nn_decentral, nn_decentral_best, nn_central_soc,
           nn_central_load, nn_decentral_soc, soc_adaptive_droop, pv_feedforward_droop, opf]
  ems_name:
    description: "A controller drawn against fixed droop: any controller_name but fixed_droop."
    enum: [nn_central, nn_decentral, nn_decentral_best, nn_central_soc, nn_central_load,
           nn_decentral_soc, soc_adaptive_droop, pv_feedforward_droop, opf]
  per_dg_soc:
    description: "One state of charge in [0, 100] [%] for every DG, or a list of one per DG
      (network.dg_buses, in that order)."
    oneOf:
      - {type: number, minimum: 0, maximum: 100}
      - {type: array, minItems: 1, items: {type: number, minimum: 0, maximum: 100}}
  per_dg_irradiance:
    description: "One irradiance of 0 or more [W/m2] for every DG, or a list of one per DG
      (network.dg_buses, in that order)."
    oneOf:
      - {type: number, minimum: 0}
      - {type: array, minItems: 1, items: {type: number, minimum: 0}}
  # A bus: its number (the paper's 1..18 on the CIGRE feeder, pandapower's index in a
  # pandapower network) or its name.
  bus:
    description: "A bus: its number (the paper's 1..18 on the CIGRE feeder, pandapower's index in a
      pandapower network) or its name."
    oneOf:
      - {type: integer, minimum: 0}
      - {type: string, minLength: 1}
  profile_source:
    description: "An hourly input file: where it is, its format, the time zone of naive timestamps
      and, for the load, how it is rescaled to p.u."
    type: object
    additionalProperties: false
    required: [path, format, timezone]
    properties:
      path:
        description: "Path of the file, relative to the working directory (the repository root)."
        type: string
        minLength: 1
      format:
        description: "File format: plain (the project's CSV), pvgis (a PVGIS 5.x hourly radiation
          export) or entsoe (an ENTSO-E Actual Total Load export); each profile allows its own
          choices."
        type: string
      timezone:
        description: "IANA zone (e.g. Europe/Oslo) of naive local timestamps in a plain file; null
          when the file's timestamps carry UTC offsets. Ignored for pvgis (UTC) and entsoe (zone in
          the header)."
        type: [string, "null"]
      rescale_pu:
        description: "[min, max] [p.u.]: the period's minimum and peak are mapped linearly to these
          fractions of the rated total load (the paper: 0.85 and 1.5); null keeps a profile that is
          already in p.u. Only the load's is read."
        oneOf:
          - {type: "null"}
          - {type: array, items: {type: number, minimum: 0}, minItems: 2, maxItems: 2}
properties:
  run:
    description: "Which scenarios the workflow builds and where their overrides come from."
    type: object
    additionalProperties: false
    required: [names, scenarios_file, sweeps]
    properties:
      names:
        description: "Scenarios to build, each defined in scenarios_file; each writes under
          results/{run}/ and is one MLflow parent run."
        type: array
        items: {type: string, pattern: "^[A-Za-z0-9][A-Za-z0-9_.-]*$"}
      scenarios_file:
        description: "YAML file of named overrides of this configuration, one mapping per scenario,
          deep-merged into it (paper: {} is the default configuration itself)."
        type: string
      sweeps:
        description: "Sweep files (config/sweeps/*.yaml); each expands a grid into scenarios that
          are built beside run.names."
        type: array
        items: {type: string}
      # Not required: config.yaml holds the default, and configs built in code (tests) may
      # leave it out; the Snakefile reads it from config.yaml.
      sweep_warn_scenarios:
        description: "Above this many scenarios (run.names plus every sweep point) a warning is
          logged with the scenario and job counts when the workflow is parsed."
        type: integer
        minimum: 1
      opf_days_per_job:
        description: "Consecutive days solved by one OPF job (solve_opf_days), each from its
          assumed start; the last job of a period takes the rest. An execution setting: the
          labels do not depend on it. 1 gives a job per day (a cluster with many cores)."
        type: integer
        minimum: 1
  stages:
    description: "Stages built for each scenario, from inputs, opf, learning, simulation; a stage
      needs the ones before it (a sweep usually stops after opf)."
    type: array
    minItems: 1
    uniqueItems: true
    items: {enum: [inputs, opf, learning, simulation]}
  tracking:
    description: "MLflow tracking, an index over the files the rules write; the files are the same
      with tracking off."
    type: object
    additionalProperties: false
    required: [enabled, tracking_uri, artifact_root, experiment, on_unreachable]
    properties:
      enabled:
        description: "true: every job logs to a child run of its scenario's parent run; false: no
          MLflow, the jobs write the same files."
        type: boolean
      tracking_uri:
        description: "MLflow tracking URI, by default an embedded SQLite store; the environment
          variable MLFLOW_TRACKING_URI overrides it."
        type: string
        minLength: 1
      artifact_root:
        description: "Local directory of the experiment's artefacts; given as a URI, or with an
          http(s) tracking server, the location is left to MLflow."
        type: string
        minLength: 1
      experiment:
        description: "Name of the MLflow experiment that holds the scenarios' parent runs."
        type: string
        minLength: 1
      on_unreachable:
        description: "What happens when the store cannot be reached or used, before the jobs start
          or while a job runs: error stops; warn logs a warning and the job goes on untracked,
          still writing its files."
        enum: [error, warn]
      relay:
        description: "true (default): one process (the tracking relay) holds the MLflow client
          for every job of an invocation, which then does not import MLflow; false: each job
          opens its own client. What is logged is the same."
        type: boolean
  seed:
    description: "Seed of the random per-DG irradiance gains (profiles.gains); also recorded as a
      tag of every tracked run."
    type: integer
    minimum: 0
    maximum: 4294967295
  bases:
    description: "Per-unit bases of the network model."
    type: object
    additionalProperties: false
    required: [s_base_kva, v_base_v, f_base_hz]
    properties:
      s_base_kva:
        description: "Three-phase power base [kVA]."
        $ref: "#/$defs/positive"
      v_base_v:
        description: "Voltage base, line-to-line RMS [V]."
        $ref: "#/$defs/positive"
      f_base_hz:
        description: "Frequency base [Hz]; f = 1 p.u. is this frequency."
        $ref: "#/$defs/positive"
  period:
    description: "Time span and step of the profiles and the OPF."
    type: object
    additionalProperties: false
    required: [start, end, step_minutes]
    properties:
      start:
        description: "First step, an ISO 8601 timestamp with an explicit UTC offset (e.g.
          2020-05-01T00:00:00+00:00)."
        type: string
      end:
        description: "End of the period, exclusive, an ISO 8601 timestamp with an explicit UTC
          offset; May 2020 at 5 minutes is 31 x 288 = 8928 steps."
        type: string
      step_minutes:
        description: "Step of the profiles and of the OPF [min]; the hourly inputs are interpolated
          linearly to it. Choices: 1, 5, 10, 15, 30, 60."
        enum: [1, 5, 10, 15, 30, 60]
  profiles:
    description: "The hourly irradiance and load files, and how they are checked, repaired and
      turned into per-DG profiles at period.step_minutes."
    type: object
    additionalProperties: false
    required: [irradiance, load, max_gap_hours, plausibility, gains]
    properties:
      irradiance:
        description: "Hourly global irradiance file [W/m2], the same for every DG before the gains."
        allOf:
          - {$ref: "#/$defs/profile_source"}
          - properties:
              format:
                description: "Irradiance file format: plain (the project's CSV) or pvgis (a PVGIS
                  5.x hourly radiation export, in UTC)."
                enum: [plain, pvgis]
      load:
        description: "Hourly load file in pu, W, kW or MW, one profile that scales all rated loads
          together; rescale_pu is required."
        allOf:
          - {$ref: "#/$defs/profile_source"}
          - required: [rescale_pu]
            properties:
              format:
                description: "Load file format: plain (the project's CSV) or entsoe (an ENTSO-E
                  Transparency Platform Actual Total Load export)."
                enum: [plain, entsoe]
      max_gap_hours:
        description: "Gaps up to this length are filled by linear interpolation and reported; a
          longer one, or one at the period's edge, stops the job [h]."
        type: integer
        minimum: 0
      plausibility:
        description: "Plausibility of each raw series over the period, before any rescaling; a
          finding stops the job naming the file, the time and the value. Constant series always
          stop."
        type: object
        additionalProperties: false
        required: [max_robust_deviations, irradiance_min_peak_w_m2, load_pu_median_range, accept]
        properties:
          max_robust_deviations:
            description: "Robust outlier test: a value this many robust deviations (1.4826 MAD)
              from the centre stops the job, per quantity [-]."
            type: object
            additionalProperties: false
            required: [irradiance, load]
            properties:
              irradiance:
                description: "Limit for the irradiance, measured upward only from the median of the
                  daily peaks (night zeros would make the MAD tiny) [-]; the shipped data reach
                  2.9."
                type: number
                exclusiveMinimum: 0
              load:
                description: "Limit for the load, on both sides of the median of all hours [-]; the
                  shipped data reach 2.3."
                type: number
                exclusiveMinimum: 0
          irradiance_min_peak_w_m2:
            description: "An irradiance whose highest hour in the period stays below this looks
              like kW/m2 and stops the job [W/m2]."
            type: number
            minimum: 0
            maximum: 1400
          load_pu_median_range:
            description: "[low, high] [p.u.]: a load file in pu whose median lies outside this
              range looks like W, kW or MW and stops the job."
            type: array
            items: {type: number, exclusiveMinimum: 0}
            minItems: 2
            maxItems: 2
          accept:
            description: "Profiles used despite findings, on purpose (e.g. [irradiance] for a
              polar-night month); each finding is logged as a warning and tracked (MLflow tag
              implausible_accepted). Choices: irradiance, load."
            type: array
            uniqueItems: true
            items: {enum: [irradiance, load]}
      gains:
        description: "Unequal irradiation: Irr_i = Irr g_i with g_i uniform in [low, high], one
          draw per DG and hourly sample, before the interpolation; 0 < low <= high <= 2."
        type: object
        additionalProperties: false
        required: [low, high]
        properties:
          low:
            description: "Lower bound of the per-DG irradiance gains [-]."
            type: number
          high:
            description: "Upper bound of the per-DG irradiance gains [-]."
            type: number
  pv:
    description: "The PV array of each DG: the module table its linear panel model is fitted to."
    type: object
    additionalProperties: false
    required: [table, n_panels, cec_module, cec_cell_temperature_c]
    properties:
      table:
        description: "CSV table of the module's panel power against irradiance (the paper's 41
          points), to which the line P_panel = c1 Irr + c2 is fitted."
        type: string
      n_panels:
        description: "PV panels per DG [-]; 232 = 8 x 29 panels of 305 W, about 70 kWp."
        type: integer
        minimum: 1
      cec_module:
        description: "Key of the same module in pvlib's CEC database, for the single-diode
          cross-check of the table."
        type: string
      cec_cell_temperature_c:
        description: "Cell temperature of the CEC cross-check [C]; 25 C is the standard test
          condition."
        type: number
        minimum: -40
        maximum: 90
  network:
    description: "The islanded network: feeder, rated loads, DG buses and ratings, load model."
    type: object
    additionalProperties: false
    required: [source, pandapower_json, loads, dg_buses, dg_rating_kva, load_model]
    properties:
      source:
        description: "cigre_lv_residential: the paper's feeder (R1..R18 of pandapower's CIGRE LV
          benchmark, buses by the paper's numbers 1..18); pandapower_json: any radial network
          written by pandapower.to_json, islanded at dg_buses, buses by pandapower's index or name."
        enum: [cigre_lv_residential, pandapower_json]
      pandapower_json:
        description: "Path of the pandapower JSON file, needed when source is pandapower_json;
          ignored for the CIGRE feeder."
        type: [string, "null"]
        minLength: 1
      loads:
        description: "Rated loads at profile value 1.0, scaled together by the one load profile;
          null takes the network's own loads (pandapower_json only, the CIGRE feeder needs them)."
        oneOf:
          - {type: "null"}
          - type: array
            minItems: 1
            items:
              description: "One rated load: its bus and its power at profile value 1.0."
              type: object
              additionalProperties: false
              required: [bus, p_kw, q_kvar]
              properties:
                bus:
                  description: "Bus of the load (the paper's 1..18 on the CIGRE feeder)."
                  $ref: "#/$defs/bus"
                p_kw:
                  description: "Rated active power of the load at profile value 1.0 [kW]."
                  $ref: "#/$defs/nonnegative"
                q_kvar:
                  description: "Rated reactive power of the load at profile value 1.0 [kvar]."
                  type: number
      dg_buses:
        description: "Buses of the grid-forming DGs, at least two; their order numbers the DGs 1..N
          for every per-DG value and event."
        type: array
        minItems: 2
        uniqueItems: true
        items: {$ref: "#/$defs/bus"}
      dg_rating_kva:
        description: "Rating of each DG's inverter [kVA], one value for every DG or one per DG: the
          droop slopes scale as m_p,i = m_p S_ref / S_i (droop.rating_ref_kva) and power is shared
          in proportion."
        $ref: "#/$defs/per_dg_positive"
      load_model:
        description: "Exponential load model P = P0 V^a_p (1 + k_pf (f - 1)), Q = Q0 V^a_q (1 +
          k_qf (f - 1)), V and f in p.u.; all zeros give constant power."
        type: object
        additionalProperties: false
        required: [a_p, a_q, k_pf, k_qf]
        properties:
          a_p:
            description: "Voltage exponent of the active load [-]; 0 constant power, 2 constant
              impedance."
            type: number
          a_q:
            description: "Voltage exponent of the reactive load [-]; 0 constant power, 2 constant
              impedance."
            type: number
          k_pf:
            description: "Frequency sensitivity of the active load [p.u./p.u.]; 0: independent of
              frequency."
            type: number
          k_qf:
            description: "Frequency sensitivity of the reactive load [p.u./p.u.]; 0: independent of
              frequency."
            type: number
  droop:
    description: "P-f and Q-V droop of the grid-forming inverters (the paper's parameter table)."
    type: object
    additionalProperties: false
    required: [m_p_rad_s_per_kw, n_q_v_per_kvar, v_n_pu, rating_ref_kva]
    properties:
      m_p_rad_s_per_kw:
        description: "Frequency droop slope of a DG of rating_ref_kva [rad/s per kW]; the paper's
          0.005 is 1.5915e-3 p.u. A DG of rating S_i gets m_p S_ref / S_i."
        $ref: "#/$defs/positive"
      n_q_v_per_kvar:
        description: "Voltage droop slope, line-to-line RMS, of a DG of rating_ref_kva [V per
          kvar]; the paper's 0.1 is 0.025 p.u. Scaled by rating like m_p."
        $ref: "#/$defs/positive"
      v_n_pu:
        description: "No-load voltage set-point of every DG [p.u.]."
        type: number
        minimum: 0.9
        maximum: 1.1
      rating_ref_kva:
        description: "The DG rating the two slopes are given for [kVA]; DGs of this rating use them
          unscaled."
        $ref: "#/$defs/positive"
  power_flow:
    description: "Newton's method of the exact droop power flow, used for the OPF's labels, the
      learning stage's physics and the month."
    type: object
    additionalProperties: false
    required: [tolerance_pu, max_iterations]
    properties:
      tolerance_pu:
        description: "Largest power mismatch at which a solution is accepted [p.u.]."
        type: number
        exclusiveMinimum: 0
        maximum: 1.0e-4
      max_iterations:
        description: "Newton steps at most; a power flow not converged by then fails."
        type: integer
        minimum: 1
        maximum: 200
  battery:
    description: "One battery per DG behind its inverter: size, SoC limits, efficiencies, converter
      rating. Per-DG keys take one value for every DG or one per DG."
    type: object
    additionalProperties: false
    required: [v_bat_v, capacity_ah, soc_initial_pct, soc_min_pct, soc_max_pct, dsoc_max_pct,
               eta_charge, eta_discharge, p_max_kw]
    properties:
      v_bat_v:
        description: "Battery voltage of each DG [V]; one value for every DG or one per DG. With
          capacity_ah it gives the stored energy V_bat C / 1000 [kWh]."
        $ref: "#/$defs/per_dg_positive"
      capacity_ah:
        description: "Rated charge capacity of each DG's battery [Ah]; one value for every DG or
          one per DG. 4500 Ah at 550 V stores 2475 kWh (the paper's commented-out value)."
        $ref: "#/$defs/per_dg_positive"
      soc_initial_pct:
        description: "State of charge of each battery at the start of the period [%]; one value or
          one per DG, within [soc_min_pct, soc_max_pct]; a spread beyond dsoc_max_pct is allowed
          (the OPF's pairwise limit is soft and flagged). The paper does not state it."
        $ref: "#/$defs/per_dg_soc"
      soc_min_pct:
        description: "Lower SoC limit of every battery [%], common to all DGs."
        type: number
        minimum: 0
        maximum: 100
      soc_max_pct:
        description: "Upper SoC limit of every battery [%], common to all DGs."
        type: number
        minimum: 0
        maximum: 100
      dsoc_max_pct:
        description: "Largest pairwise SoC difference |SoC_i - SoC_j| the OPF allows [%]; the
          initial SoCs must keep to it too."
        type: number
        minimum: 0
        maximum: 100
      eta_charge:
        description: "Charge efficiency [-]: charging at P stores eta_c P. 1.0 with eta_discharge
          1.0 gives the paper's lossless SoC equation."
        type: number
        exclusiveMinimum: 0
        maximum: 1
      eta_discharge:
        description: "Discharge efficiency [-]: discharging at P draws P / eta_d from the cells."
        type: number
        exclusiveMinimum: 0
        maximum: 1
      p_max_kw:
        description: "Converter rating of each DG's battery [kW]: the OPF's charge and discharge
          limit and the big-M of its charge/discharge binary; one value or one per DG."
        $ref: "#/$defs/per_dg_positive"
  opf:
    description: "The MILP OPF, one per step of period.step_minutes, that labels the f_n set-points
      balancing the SoCs: limits, f_n bands, objective, linearisation, solver."
    type: object
    additionalProperties: false
    required: [f_min_pu, f_max_pu, v_min_pu, v_max_pu, sharing_error_max_pct,
               loss_max_frac_rated_load, fn_band, penalties, tie_break, linearisation, solver,
               days, label_check, envelope]
    properties:
      f_min_pu:
        description: "Lower limit of the system frequency [p.u.]; 0.98 is -2 %, EN 50160 for
          islanded systems (the paper's table says 0.95..1.0)."
        type: number
        minimum: 0.5
        maximum: 1.5
      f_max_pu:
        description: "Upper limit of the system frequency [p.u.]; 1.02 is +2 %."
        type: number
        minimum: 0.5
        maximum: 1.5
      v_min_pu:
        description: "Lower limit of every bus voltage [p.u.]."
        type: number
        minimum: 0.5
        maximum: 1.5
      v_max_pu:
        description: "Upper limit of every bus voltage [p.u.]."
        type: number
        minimum: 0.5
        maximum: 1.5
      sharing_error_max_pct:
        description: "Largest power-sharing error epsilon = |P_inv,i - P_share,i| / P_share,i of
          any DG [%], against its share by rating (P_avg for equal ratings)."
        type: number
        minimum: 0
      loss_max_frac_rated_load:
        description: "Line losses at most this fraction of the total rated load [-]; 0.10 is 10 %."
        type: number
        minimum: 0
      fn_band:
        description: "The load-dependent band of the no-load frequency set-points f_n: K equal
          bands over [low_pu, high_pu], chosen by the load over its maximum."
        type: object
        additionalProperties: false
        required: [low_pu, high_pu, steps, higher_load_lower_band]
        properties:
          low_pu:
            description: "Bottom of the range the f_n bands divide [p.u.]; not below f_min_pu."
            type: number
            minimum: 0.5
            maximum: 1.5
          high_pu:
            description: "Top of the range the f_n bands divide [p.u.]."
            type: number
            minimum: 0.5
            maximum: 1.5
          steps:
            description: "Numbers K of f_n bands, one OPF dataset each; K = 1 is the paper's run
              with fixed bounds (the droop effect lost), K = 20 its main dataset."
            type: array
            minItems: 1
            uniqueItems: true
            items: {type: integer, minimum: 1, maximum: 1000}
          higher_load_lower_band:
            description: "true: a higher load gets a lower band (the paper's commented-out table);
              false: a higher load gets a higher band (the paper's prose)."
            type: boolean
      penalties:
        description: "Weights of the slacks in the objective, whose main term is the sum of
          pairwise SoC differences [%]."
        type: object
        additionalProperties: false
        required: [curtailment_per_kw, shedding_per_kw, soc_limit_excess_per_pct,
                   sharing_excess_per_kw]
        properties:
          soc_limit_excess_per_pct:
            description: "Weight of a pairwise SoC difference beyond battery.dsoc_max_pct [per %
              of excess]: the limit is soft, so that a step from an unequal start stays
              solvable; every use is flagged in the labels (dsoc_excess_pct)."
            $ref: "#/$defs/positive"
          sharing_excess_per_kw:
            description: "Weight of a DG's power beyond the sharing limit [per kW of excess];
              below shedding_per_kw, so that a DG with an empty battery hands its share to the
              others before load is shed; flagged in the labels (sharing_excess_kW)."
            $ref: "#/$defs/positive"
          curtailment_per_kw:
            description: "Weight of curtailed PV power [% SoC difference per kW]."
            $ref: "#/$defs/positive"
          shedding_per_kw:
            description: "Weight of shed load [% SoC difference per kW]; 100 weighs shedding 100
              times the default curtailment."
            $ref: "#/$defs/positive"
      tie_break:
        description: "A small secondary objective term that picks one label once the SoCs are equal
          and the f_n level is free."
        type: object
        additionalProperties: false
        required: [kind, weight]
        properties:
          kind:
            description: "band_centre: |mean(f_n) - band centre| in per mille of f_base;
              power_sharing: sum |P_inv,i - P_share,i| [kW]; none: the solver's arbitrary vertex
              (the paper's behaviour)."
            enum: [band_centre, power_sharing, none]
          weight:
            description: "Weight of the tie-break term against the SoC terms [-]; 0 switches it
              off."
            $ref: "#/$defs/nonnegative"
      linearisation:
        description: "Successive linearisation: the MILP's network model is re-expanded at the
          exact droop power flow of its own label until the two agree to these tolerances."
        type: object
        additionalProperties: false
        required: [max_iterations, tol_f_pu, tol_p_kw]
        properties:
          max_iterations:
            description: "Linearisation rounds per step at most; a step that does not agree by then
              is kept and counted as not converged."
            type: integer
            minimum: 1
            maximum: 50
          tol_f_pu:
            description: "Largest frequency difference between the MILP and the exact power flow
              [p.u.]."
            $ref: "#/$defs/positive"
          tol_p_kw:
            description: "Largest difference of any inverter's active power between the MILP and
              the exact power flow [kW]."
            $ref: "#/$defs/positive"
      solver:
        description: "HiGHS options; its threads are the Snakemake rule's threads."
        type: object
        additionalProperties: false
        required: [backend, random_seed, mip_rel_gap, mip_abs_gap, time_limit_s]
        properties:
          backend:
            description: "How each step's linear model is solved: highs (the compiled problem
              on one persistent, warm-started HiGHS instance; the MILP as the best of the
              2^N_DG charge/discharge patterns) or cvxpy (problem.solve with HiGHS's branch and
              bound at every step, the reference)."
            enum: [highs, cvxpy]
          random_seed:
            description: "HiGHS random_seed, fixed so that a rerun gives the same labels."
            type: integer
            minimum: 0
            maximum: 2147483647
          mip_rel_gap:
            description: "Relative MIP gap at which HiGHS stops [-]; an optimal step above it is
              reported as gap_exceeded."
            $ref: "#/$defs/nonnegative"
          mip_abs_gap:
            description: "Absolute MIP gap at which HiGHS stops [objective units]."
            $ref: "#/$defs/nonnegative"
          time_limit_s:
            description: "Time limit of one HiGHS solve [s]."
            $ref: "#/$defs/positive"
      days:
        description: "Days are solved in parallel from starting SoCs assumed by a pre-pass, then
          checked in order against their true starts and kept, shifted or solved again."
        type: object
        additionalProperties: false
        required: [start_deviation_tol_pct, soc_limit_margin_pct, prepass_loss_frac]
        properties:
          start_deviation_tol_pct:
            description: "A day is kept when its assumed and true starts differ by at most this,
              and kept shifted when they differ by a common offset to within this [%]."
            $ref: "#/$defs/positive"
          soc_limit_margin_pct:
            description: "A day is kept shifted only if no SoC, shifted or not, came within this of
              battery.soc_min_pct or soc_max_pct [%]."
            $ref: "#/$defs/nonnegative"
          prepass_loss_frac:
            description: "Line losses as a fraction of the load assumed by the aggregate-energy
              pre-pass that plans each day's start [-]."
            type: number
            minimum: 0
            maximum: 0.5
      label_check:
        description: "Tolerances of the labels against the exact droop power flow (reported, not
          enforced)."
        type: object
        additionalProperties: false
        required: [p_inv_tol_kw, f_tol_pu]
        properties:
          p_inv_tol_kw:
            description: "A label is within tolerance when every inverter's power differs from the
              exact power flow's by at most this [kW] (and its frequency by at most f_tol_pu)."
            $ref: "#/$defs/positive"
          f_tol_pu:
            description: "A label is within tolerance when its frequency differs from the exact
              power flow's by at most this [p.u.] (and every inverter's power by at most
              p_inv_tol_kw)."
            $ref: "#/$defs/positive"
      envelope:
        description: "Labels over the operating envelope, added to the month's for training
          (learning.envelope): a Latin hypercube over the common irradiance, the per-DG gains and
          the load, one step OPF per point from equal SoC."
        type: object
        additionalProperties: false
        required: [samples, seed, load_pu, irradiance_max_w_m2, soc_pct]
        properties:
          samples:
            description: "Points per band count K [-]; 0 switches the envelope off (then
              learning.envelope must be false)."
            type: integer
            minimum: 0
          seed:
            description: "Seed of the Latin hypercube."
            type: integer
            minimum: 0
          load_pu:
            description: "[low, high] load range of the points [p.u. of the rated total load]; a
              design range of the network (half to twice the rated load), not fitted to the cases."
            type: array
            items: {type: number, exclusiveMinimum: 0}
            minItems: 2
            maxItems: 2
          irradiance_max_w_m2:
            description: "Largest common irradiance of the points [W/m2]; null: the month's peak
              per-DG irradiance over profiles.gains.high."
            anyOf:
              - {type: "null"}
              - {type: number, exclusiveMinimum: 0}
          soc_pct:
            description: "Equal starting SoC of every point [%], strictly within the battery's SoC
              limits."
            type: number
            minimum: 0
            maximum: 100
      imbalance:
        description: "Labels with imbalance for the SoC-aware formulations, and how fast the OPF
          rebalances (nnems.opf.imbalance): the month's first days from unequal starts, an
          envelope with SoC-deviation dimensions, and a study of the rebalancing time against the
          voltage ceiling and unequal capacities."
        type: object
        additionalProperties: false
        required: [steps, starts, days, rebalancing_threshold_pp, envelope, small_deviations,
                   study]
        properties:
          steps:
            description: "Band counts K whose labels with imbalance are built; each must be in
              opf.fn_band.steps. The SoC-aware formulations are trained at these K only; empty:
              none."
            type: array
            uniqueItems: true
            items: {type: integer, minimum: 1}
          starts:
            description: "Starting SoC of each perturbed run of the month's first days, one list
              of one value per DG [%] (network.dg_buses, in that order)."
            type: array
            minItems: 1
            items: {type: array, minItems: 1, items: {type: number, minimum: 0, maximum: 100}}
          days:
            description: "Days of the month solved from each start [-]; the spread must fall
              below the threshold within them for a rebalancing time to be reported."
            type: integer
            minimum: 1
          rebalancing_threshold_pp:
            description: "SoC spread that counts as rebalanced [percentage points]."
            type: number
            exclusiveMinimum: 0
          envelope:
            description: "The SoC-deviation envelope: opf.envelope's box (load, irradiance, gains,
              mean SoC) with each DG's SoC deviation from the mean drawn as well."
            type: object
            additionalProperties: false
            required: [samples, seed, soc_deviation_pp]
            properties:
              samples:
                description: "Points per K [-]; 0: none."
                type: integer
                minimum: 0
              seed:
                description: "Seed of its Latin hypercube."
                type: integer
                minimum: 0
              soc_deviation_pp:
                description: "Largest draw of each DG's deviation from the mean SoC [percentage
                  points]; pairwise differences reach twice this, beyond the pairwise limit
                  battery.dsoc_max_pct."
                type: number
                exclusiveMinimum: 0
          small_deviations:
            description: "Labels at small SoC deviations: the SoC-deviation envelope's box, each
              point's deviation scale drawn log-uniformly from soc_deviation_min_pp up to
              envelope.soc_deviation_pp, so that the deviations below 0.1 pp, where a step
              OPF's label responds in proportion, are sampled; trained on by
              learning.small_deviation_formulations."
            type: object
            additionalProperties: false
            required: [samples, seed, soc_deviation_min_pp]
            properties:
              samples:
                description: "Points per K [-]; 0: none."
                type: integer
                minimum: 0
              seed:
                description: "Seed of its Latin hypercube."
                type: integer
                minimum: 0
              soc_deviation_min_pp:
                description: "Smallest deviation scale [percentage points]; below
                  envelope.soc_deviation_pp."
                type: number
                exclusiveMinimum: 0
          study:
            description: "Rebalancing of every start under other physics (not training data):
              every voltage ceiling, and every capacity set at the scenario's own ceiling."
            type: object
            additionalProperties: false
            required: [v_max_pu, capacity_ah]
            properties:
              v_max_pu:
                description: "Voltage ceilings to compare [p.u.]; the scenario's own opf.v_max_pu
                  is the perturbed run itself."
                type: array
                uniqueItems: true
                items: {type: number, minimum: 0.9, maximum: 1.2}
              capacity_ah:
                description: "Battery capacity sets to compare, one list of one value per DG [Ah]."
                type: array
                items: {type: array, minItems: 1, items: {type: number, exclusiveMinimum: 0}}
  figures:
    description: "Which OPF figures are drawn."
    type: object
    additionalProperties: false
    required: [opf_steps]
    properties:
      opf_steps:
        description: "Band counts K whose OPF figures are drawn (month, f vs P_inv, f_n surface);
          each one of opf.fn_band.steps."
        type: array
        items: {type: integer, minimum: 1}
  learning:
    description: "The learned EMS: the ablation grid, training, the rows used and the evaluation
      through the exact droop power flow."
    type: object
    additionalProperties: false
    required: [formulations, hidden, seeds, optimiser, max_epochs, max_fail, split, envelope,
               exclude, baselines, physics, paper_variant, fixed_point, best_decentral_K,
               small_deviation_formulations]
    properties:
      envelope:
        description: "true: train on the month and the operating envelope (opf.envelope); false:
          the month only (the paper). The split is drawn over all kept rows."
        type: boolean
      formulations:
        description: "Formulations trained for every K of opf.fn_band.steps: central (one network,
          all P_pv and f to all f_n), decentral (one network per DG, (P_pv_i, f) to f_n_i), and
          their -pset forms, which learn the droop power set-point (f_n - f) / m_p [kW]. The
          SoC-aware ones, trained at the K of opf.imbalance.steps only, on the labels with
          imbalance too: central-soc (P_pv_i, SoC_dev_i, f; it learns the set-point),
          central-load (P_pv_i, P_load, fn_lower, SoC_dev_i; loop-conditioned), decentral-soc
          (per DG P_pv_i, SoC_dev_i; it learns the battery share, PV fed forward),
          decentral-soc-f (the same with f, in the battery-share frame, as an input) and
          decentral-soc-fn (per DG P_pv_i, f, SoC_dev_i learned as f_n, decentral-soc's form
          before the battery share)."
        type: array
        minItems: 1
        uniqueItems: true
        items: {enum: [central, decentral, central-pset, decentral-pset, central-soc,
                       central-load, decentral-soc, decentral-soc-f, decentral-soc-fn]}
      hidden:
        description: "Hidden tanh neurons per network, the ablation grid; the same in all scenarios
          (it names the rules' outputs)."
        type: array
        minItems: 1
        uniqueItems: true
        items: {type: integer, minimum: 1, maximum: 200}
      seeds:
        description: "Seeds of the ablation grid, each seeding a variant's split, initial weights
          and Adam batches; the same in all scenarios."
        type: array
        minItems: 1
        uniqueItems: true
        items: {type: integer, minimum: 0, maximum: 2147483647}
      optimiser:
        description: "lm: full-batch Levenberg-Marquardt (the paper); adam: mini-batch Adam."
        enum: [lm, adam]
      max_epochs:
        description: "LM epochs at most (MATLAB's default is 1000; early stopping ends most); Adam
          keeps its own limit of 500."
        type: integer
        minimum: 1
        maximum: 100000
      max_fail:
        description: "LM stops after this many consecutive epochs without a new best validation
          loss (MATLAB's max_fail, validation checks); Adam keeps its own limit of 50."
        type: integer
        minimum: 1
        maximum: 1000
      split:
        description: "Random train / validation / test fractions [-], each above 0 and summing to 1
          (the paper: 0.8, 0.1, 0.1)."
        type: array
        minItems: 3
        maxItems: 3
        items: {$ref: "#/$defs/fraction"}
      exclude:
        description: "Rows left out of training and evaluation, counted in every model card: with
          load shedding or PV curtailment the droop relation includes unserved load or unused PV,
          which are not inputs of the network."
        type: object
        additionalProperties: false
        required: [shedding, curtailment, slack_tol_kw]
        properties:
          shedding:
            description: "Leave out the rows whose load shedding exceeds slack_tol_kw."
            type: boolean
          curtailment:
            description: "Leave out the rows whose PV curtailment exceeds slack_tol_kw."
            type: boolean
          slack_tol_kw:
            description: "Above this a shedding or curtailment slack counts as used [kW]."
            $ref: "#/$defs/nonnegative"
      baselines:
        description: "Non-neural baselines fitted on the same split: linear (linear regression) and
          knn5 (distance-weighted 5 nearest neighbours on inputs scaled to [-1, 1])."
        type: array
        uniqueItems: true
        items: {enum: [linear, knn5]}
      physics:
        description: "Evaluation of set-points through the exact droop power flow: violations of
          the V band, f band and power-sharing limit are counted above eps, 10 eps and 100 eps."
        type: object
        additionalProperties: false
        required: [eps_v_pu, eps_f_pu, eps_sharing_pct, sharing_min_p_avg_kw]
        properties:
          eps_v_pu:
            description: "Violation threshold of the voltage band's excess [p.u.]."
            $ref: "#/$defs/positive"
          eps_f_pu:
            description: "Violation threshold of the frequency band's excess [p.u.]."
            $ref: "#/$defs/positive"
          eps_sharing_pct:
            description: "Violation threshold of the power-sharing limit's excess [%]."
            $ref: "#/$defs/positive"
          sharing_min_p_avg_kw:
            description: "Below this mean inverter power the sharing error is undefined and not
              counted [kW]."
            $ref: "#/$defs/nonnegative"
      paper_variant:
        description: "The paper's network, the central variant at K, hidden and seed, which must be
          in the ablation grid; it gets the closed-loop fixed-point study and sets the ablation
          figures' fixed K and hidden size."
        type: object
        additionalProperties: false
        required: [K, hidden, seed]
        properties:
          K:
            description: "Band count K of the paper's network (the paper: 20); one of
              opf.fn_band.steps."
            type: integer
            minimum: 1
          hidden:
            description: "Hidden neurons of the paper's network (the paper: 10); one of
              learning.hidden."
            type: integer
            minimum: 1
          seed:
            description: "Seed of the paper's network; one of learning.seeds."
            type: integer
            minimum: 0
      fixed_point:
        description: "The paper variant's EMS loop f -> NN -> f_n -> f iterated to its fixed point
          at every month test row of its split, from the band centre, the neighbouring band and
          every case's fixed f_n; the same for the central variants of the formulations listed."
        type: object
        additionalProperties: false
        required: [tol_pu, max_iter, fd_step_pu, formulations]
        properties:
          formulations:
            description: "Further central formulations studied at the paper variant's K, hidden
              size and seed (each must be in learning.formulations)."
            type: array
            uniqueItems: true
            items: {enum: [central-pset, central-soc, central-load]}
          tol_pu:
            description: "Converged when successive frequencies differ by at most this [p.u.]."
            $ref: "#/$defs/positive"
          max_iter:
            description: "Iterations of the loop at most per row."
            type: integer
            minimum: 1
            maximum: 10000
          fd_step_pu:
            description: "Half-width of the central difference that measures the loop gain,
              relative to max(1, |f|) [p.u.]."
            $ref: "#/$defs/positive"
      best_decentral_K:
        description: "K at which the decentralised variant with the smallest mean P_bat error
          through the physics is chosen and kept as best_decentral; one of opf.fn_band.steps."
        type: integer
        minimum: 1
      small_deviation_formulations:
        description: "SoC-aware formulations (each in learning.formulations) that train on the
          labels at small SoC deviations (opf.imbalance.small_deviations) as well."
        type: array
        uniqueItems: true
        items: {enum: [central-soc, central-load, decentral-soc, decentral-soc-f,
                       decentral-soc-fn]}
  simulation:
    description: "Closed loop: the paper's 40 s cases in a dynamic model, and the month in
      quasi-static closed loop."
    type: object
    additionalProperties: false
    required: [dynamics, cases, controllers, metrics, month, soc_droop_gain_study]
    properties:
      dynamics:
        description: "Reduced-order phasor model of the droop inverters (Pogaku, Prodanovic & Green
          2007); battery, droop, network and load model come from their sections, the PV line from
          pv_fit.json and the panels per DG from pv.n_panels."
        type: object
        additionalProperties: false
        required: [omega_c_rad_s, tau_pv_s, dt_s, output_interval_s, method, network_tol_pu,
                   network_max_iter]
        properties:
          omega_c_rad_s:
            description: "Cut-off of the first-order low-pass filters of the inverters' power
              measurement [rad/s]; 31.41 from Pogaku et al. (2007), Table I."
            type: number
            exclusiveMinimum: 0
          tau_pv_s:
            description: "Time constant of the PV output following its MPPT power [s]; not in the
              paper, 0.1 is typical of a P&O MPPT with a boost converter."
            type: number
            exclusiveMinimum: 0
          dt_s:
            description: "Fixed integration step [s]."
            type: number
            exclusiveMinimum: 0
          output_interval_s:
            description: "Sample interval of the written traces [s]; a multiple of dt_s."
            type: number
            exclusiveMinimum: 0
          method:
            description: "Integration scheme: rk4 or euler (euler: one network solve per step
              instead of four)."
            enum: [rk4, euler]
          network_tol_pu:
            description: "Convergence of the load-bus voltage fixed point in each network solve, as
              its largest change [p.u.]."
            type: number
            exclusiveMinimum: 0
          network_max_iter:
            description: "Iterations of that fixed point at most per network solve."
            type: integer
            minimum: 1
      cases:
        description: "The 40 s test cases by name (lower-case letters and underscores); each is
          simulated once per controller it lists."
        type: object
        minProperties: 1
        propertyNames: {pattern: "^[a-z_]+$"}
        additionalProperties:
          description: "One test case: the plant's initial state, the fixed droop set-point until
            the controller is enabled, the step events, and the controllers that run it."
          type: object
          additionalProperties: false
          required: [duration_s, irr_w_m2, load_scale, soc_pct, f_n_pu, capacity_ah, events,
                     controllers, ems]
          properties:
            duration_s:
              description: "Simulated time [s]."
              type: number
              exclusiveMinimum: 0
            irr_w_m2:
              description: "Initial irradiation of each DG [W/m2]; one value for every DG or one
                per DG."
              $ref: "#/$defs/per_dg_irradiance"
            load_scale:
              description: "Multiplier of the rated loads (network.loads) [-]; the discharging
                case's 1.66 lies outside the training range."
              type: number
              minimum: 0
            soc_pct:
              description: "Initial SoC of each DG's battery [%]; one value for every DG or one per
                DG. Its mean is the SoC droop's reference in the case."
              $ref: "#/$defs/per_dg_soc"
            f_n_pu:
              description: "Fixed droop set-point f_n of every DG until the enable event, and
                fixed_droop's for the whole case [p.u.] (1.005 is 50.25 Hz); also the SoC droop's
                f_n0."
              type: number
              minimum: 0.9
              maximum: 1.1
            capacity_ah:
              description: "Battery capacity in this case [Ah], replacing battery.capacity_ah; one
                value or one per DG. 5 Ah at 550 V (2.75 kWh) makes the SoC differences move
                visibly in 40 s."
              $ref: "#/$defs/per_dg_positive"
            events:
              description: "Step changes, applied at the first integration step with t >= t_s, in
                time order (ties in list order). The balancing metrics need an enable event."
              type: array
              items:
                oneOf:
                  - type: object
                    description: "Irradiation event: the irradiation of one DG steps to a new
                      value."
                    additionalProperties: false
                    required: [kind, t_s, dg, irr_w_m2]
                    properties:
                      kind:
                        description: "Event kind: irradiation."
                        const: irradiation
                      t_s:
                        description: "Time of the event from the start of the case [s]."
                        type: number
                        minimum: 0
                      dg:
                        description: "DG number, 1..N in the order of network.dg_buses."
                        type: integer
                        minimum: 1
                      irr_w_m2:
                        description: "New irradiation of that DG [W/m2]; its PV output follows with
                          tau_pv_s."
                        type: number
                        minimum: 0
                  - type: object
                    description: "Load event: a load is added on one bus."
                    additionalProperties: false
                    required: [kind, t_s, bus, p_kw, q_kvar]
                    properties:
                      kind:
                        description: "Event kind: load."
                        const: load
                      t_s:
                        description: "Time of the event from the start of the case [s]."
                        type: number
                        minimum: 0
                      bus:
                        description: "Bus the load is added on (the paper's 1..18 on the CIGRE
                          feeder)."
                        $ref: "#/$defs/bus"
                      p_kw:
                        description: "Active power added to the bus's load [kW], not scaled by
                          load_scale."
                        type: number
                      q_kvar:
                        description: "Reactive power added to the bus's load [kvar], not scaled by
                          load_scale."
                        type: number
                  - type: object
                    description: "Enable event: the controller takes over the set-points from the
                      fixed droop f_n_pu."
                    additionalProperties: false
                    required: [kind, t_s]
                    properties:
                      kind:
                        description: "Event kind: enable."
                        const: enable
                      t_s:
                        description: "Time the controller takes over [s]; the balancing metrics are
                          measured around it."
                        type: number
                        minimum: 0
            controllers:
              description: "Controllers the case is simulated with, one run each: fixed_droop
                (constant f_n, the metrics' baseline), nn_central, nn_decentral, nn_decentral_best,
                the SoC-aware networks, soc_adaptive_droop, pv_feedforward_droop, opf (the MILP step
                OPF, the reference)."
              type: array
              minItems: 1
              uniqueItems: true
              items: {$ref: "#/$defs/controller_name"}
            ems:
              description: "The controller drawn against fixed droop in the case's figure; one of
                the case's controllers: nn_central, nn_decentral, nn_decentral_best,
                soc_adaptive_droop or opf."
              $ref: "#/$defs/ems_name"
      controllers:
        description: "Settings of the controllers that the cases and the month run."
        type: object
        additionalProperties: false
        required: [ems, models, soc_adaptive_droop, pv_feedforward_droop, opf]
        properties:
          ems:
            description: "Sampling and communication of the EMS. The loop f -> NN -> f_n -> f has a
              gain near 0.99 and settles in about 80 samples."
            type: object
            additionalProperties: false
            required: [sample_period_s, delay_s, decentral_sample_period_s]
            properties:
              sample_period_s:
                description: "Sample period T_s of the central NN-EMS in the cases, and of the EMS
                  loop between the month's profile steps [s]; the paper states none."
                type: number
                exclusiveMinimum: 0
              delay_s:
                description: "Communication delay of the central set-points (nn_central and opf) in
                  the cases [s]; the decentralised controllers have none."
                type: number
                minimum: 0
              decentral_sample_period_s:
                description: "Sample period of the decentralised NN controllers in the cases [s];
                  each reads its own inverter's frequency, a local loop that is unstable at 10 ms
                  and settles at 0.1 s."
                type: number
                exclusiveMinimum: 0
          models:
            description: "Variant of the learning stage each NN controller loads, from
              results/{run}/models/{variant}/model.pt."
            type: object
            additionalProperties: false
            required: [nn_central, nn_decentral, nn_decentral_best, nn_central_soc,
                       nn_central_load, nn_decentral_soc]
            properties:
              nn_central:
                description: "Variant run as nn_central; central_K20_h10_s0 is the paper's network."
                type: string
                minLength: 1
              nn_decentral:
                description: "Variant run as nn_decentral; decentral_K20_h10_s0 is the paper's
                  decentralised structure."
                type: string
                minLength: 1
              nn_decentral_best:
                description: "Variant run as nn_decentral_best; best_decentral is the learning
                  stage's choice (learning.best_decentral_K)."
                type: string
                minLength: 1
              nn_central_soc:
                description: "Variant run as nn_central_soc, a central-soc network
                  (P_pv_i, f, SoC_dev_i -> f_n_i)."
                type: string
                minLength: 1
              nn_central_load:
                description: "Variant run as nn_central_load, a central-load network
                  (P_pv_i, P_load, fn_lower, SoC_dev_i -> f_n_i), loop-conditioned."
                type: string
                minLength: 1
              nn_decentral_soc:
                description: "Variant run as nn_decentral_soc, a decentral-soc network
                  (per DG P_pv_i, SoC_dev_i -> f_n_i, the mean SoC broadcast; or a
                  decentral-soc-fn variant, per DG P_pv_i, f, SoC_dev_i)."
                type: string
                minLength: 1
          soc_adaptive_droop:
            description: "Communication-free SoC droop (Lu et al. 2015, small-signal form): f_n =
              f_n0 + k (SoC - SoC_ref), clipped to [f_n_min_pu, f_n_max_pu]."
            type: object
            additionalProperties: false
            required: [k_soc_pu_per_pct, f_n_min_pu, f_n_max_pu]
            properties:
              k_soc_pu_per_pct:
                description: "Gain k [p.u. per %]; 1e-4 moves 6.3 kW per % of SoC difference (time
                  constant 16 s at 2.75 kWh, 3.9 h at 2475 kWh)."
                type: number
                minimum: 0
              f_n_min_pu:
                description: "Lower clip of the SoC droop's f_n [p.u.]."
                type: number
                minimum: 0.9
                maximum: 1.1
              f_n_max_pu:
                description: "Upper clip of the SoC droop's f_n [p.u.]."
                type: number
                minimum: 0.9
                maximum: 1.1
          pv_feedforward_droop:
            description: "Communication-free droop with each DG's PV power fed forward: f_n_i =
              f_ref + m_p,i P_pv_i / S_base + k (SoC_i - SoC_ref), clipped to [f_n_min_pu,
              f_n_max_pu]; SoC_ref as the SoC droop's."
            type: object
            additionalProperties: false
            required: [f_ref_pu, k_soc_pu_per_pct, f_n_min_pu, f_n_max_pu]
            properties:
              f_ref_pu:
                description: "Frequency at which the batteries give no power in total [p.u.]."
                type: number
                minimum: 0.9
                maximum: 1.1
              k_soc_pu_per_pct:
                description: "SoC gain k [p.u. per %]; 0 keeps the SoCs as they are."
                type: number
                minimum: 0
              f_n_min_pu:
                description: "Lower clip of f_n [p.u.]."
                type: number
                minimum: 0.9
                maximum: 1.1
              f_n_max_pu:
                description: "Upper clip of f_n [p.u.]."
                type: number
                minimum: 0.9
                maximum: 1.1
          opf:
            description: "The MILP step OPF (opf section) solved at each of its samples in the
              cases, with the case's capacity and its sample period as the step; curtailment and
              shedding are reported, not applied."
            type: object
            additionalProperties: false
            required: [steps, load_norm_pu, sample_period_s]
            properties:
              steps:
                description: "Band count K of the OPF controller's f_n bands over opf.fn_band in
                  the cases."
                type: integer
                minimum: 1
              load_norm_pu:
                description: "The measured load over this, capped at 1, picks the f_n band [p.u.];
                  the training month's peak load (profiles.load.rescale_pu[1])."
                type: number
                exclusiveMinimum: 0
              sample_period_s:
                description: "Sample period of the OPF controller in the cases, also its SoC step
                  [s]; 0.1 s meets the 20 s budget of a 40 s case."
                type: number
                exclusiveMinimum: 0
      metrics:
        description: "Windows of the cases' balancing metrics (the P_bat spread), and the target."
        type: object
        additionalProperties: false
        required: [before_window_s, settle_s, load_step_settle_s, final_window_s, loop_tol_pu,
                   target_reduction_pct]
        properties:
          before_window_s:
            description: "Length of the window before enable, [enable - w, enable), over which the
              spread before is averaged; also the length of the window after the load step [s]."
            type: number
            exclusiveMinimum: 0
          settle_s:
            description: "The spread after is averaged from enable + settle_s to the load step or
              the end [s]."
            type: number
            minimum: 0
          load_step_settle_s:
            description: "The spread after the load step is measured from t_ls + load_step_settle_s
              [s]."
            type: number
            minimum: 0
          final_window_s:
            description: "Last stretch before the load step (or the end) that gives the settled
              spread and the loop-convergence check [s]."
            type: number
            exclusiveMinimum: 0
          loop_tol_pu:
            description: "The loop counts as converged when every f_n moved by at most this over
              the final window [p.u.]."
            type: number
            exclusiveMinimum: 0
          target_reduction_pct:
            description: "Target: nn_central cuts the P_bat spread by at least this against fixed
              droop, from settle_s after enable and through the load step [%] (issue 5)."
            type: number
            minimum: 0
            maximum: 100
      month:
        description: "The month in quasi-static closed loop: one exact droop power flow per step,
          from battery.soc_initial_pct with the battery section's capacities and efficiencies."
        type: object
        additionalProperties: false
        required: [step_minutes, controllers, fixed_droop_f_n_pu, soc_ref_pct, opf_steps,
                   fixed_point, drift_target_pp, starts, rebalancing_threshold_pp]
        properties:
          step_minutes:
            description: "Step of the month [min]: 5 (the default profiles' step) or 1 (the
              profiles interpolated linearly); it must divide period.step_minutes."
            enum: [1, 5]
          controllers:
            description: "Controllers run over the month (the same choices as a case's); opf is the
              reference of the regret and of the SoC drift."
            type: array
            minItems: 1
            uniqueItems: true
            items: {$ref: "#/$defs/controller_name"}
          fixed_droop_f_n_pu:
            description: "Fixed droop set-point of the month [p.u.], also every controller's
              initial f_n and the SoC droop's f_n0."
            type: number
            minimum: 0.9
            maximum: 1.1
          soc_ref_pct:
            description: "SoC droop reference SoC_ref in the month [%]."
            type: number
            minimum: 0
            maximum: 100
          opf_steps:
            description: "Band count K of the OPF controller's f_n bands in the month, the load
              normalised by the month's own maximum."
            type: integer
            minimum: 1
          fixed_point:
            description: "The EMS loop between profile steps (T_s from controllers.ems): fixed
              point of f -> controller -> f_n -> f (Steffensen), the samples iterated directly
              where the loop gain is >= 1."
            type: object
            additionalProperties: false
            required: [tol_pu, max_iter, fd_step_pu]
            properties:
              tol_pu:
                description: "Converged when successive frequencies differ by at most this [p.u.]."
                type: number
                exclusiveMinimum: 0
              max_iter:
                description: "EMS samples per step at most, further capped by the step over T_s."
                type: integer
                minimum: 1
              fd_step_pu:
                description: "Half-width of the central difference of the loop gain [p.u.]."
                type: number
                exclusiveMinimum: 0
          drift_target_pp:
            description: "Target: a controller's SoC spread stays within this of the OPF's at every
              step [percentage points]; issue 5 sets it for the central NN-EMS."
            type: number
            minimum: 0
          starts:
            description: "Further months from other starting SoCs: name (lower-case letters and
              digits) to one SoC per DG [%] (network.dg_buses, in that order). Every controller of
              the month drives each; results/{run}/sim/month/start-{name}/."
            type: object
            propertyNames: {pattern: "^[a-z0-9]+$"}
            additionalProperties:
              type: array
              minItems: 1
              items: {type: number, minimum: 0, maximum: 100}
          rebalancing_threshold_pp:
            description: "SoC spread that counts as rebalanced in the month's summary [percentage
              points]."
            type: number
            exclusiveMinimum: 0
      soc_droop_gain_study:
        description: "The SoC-adaptive droop's month from every start of month.starts at each of
          these gains, judged by the limits the OPF keeps; the same limits judge every
          controller's months from those starts."
        type: object
        additionalProperties: false
        required: [k_soc_pu_per_pct, limits]
        properties:
          k_soc_pu_per_pct:
            description: "Gains of the SoC droop [p.u. per %], each one month per start."
            type: array
            minItems: 1
            uniqueItems: true
            items: {type: number, exclusiveMinimum: 0}
          limits:
            description: "What a rebalancing month must keep to count."
            type: object
            additionalProperties: false
            required: [v_excess_tol_pu, sharing_beyond_steps_max]
            properties:
              v_excess_tol_pu:
                description: "Largest bus voltage above opf.v_max_pu that still counts as kept
                  [p.u.]."
                type: number
                minimum: 0
              sharing_beyond_steps_max:
                description: "Steps beyond opf.sharing_error_max_pct that still count as kept."
                type: integer
                minimum: 0
