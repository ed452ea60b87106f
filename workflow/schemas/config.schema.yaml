# JSON schema of config.yaml (and of each scenario after its overrides are merged).
# additionalProperties: false everywhere, so a misspelt key stops the run.
# Cross-field checks (f_min < f_max, ...) live in src/nnems/config.py.
$schema: "https://json-schema.org/draft/2020-12/schema"
type: object
additionalProperties: false
required: [run, tracking, seed, bases, period, profiles, pv, network, droop, power_flow, battery,
           opf, figures, learning]
$defs:
  positive: {type: number, exclusiveMinimum: 0}
  nonnegative: {type: number, minimum: 0}
  fraction: {type: number, minimum: 0, maximum: 1}
  profile_source:
    type: object
    additionalProperties: false
    required: [path, format, timezone]
    properties:
      path: {type: string, minLength: 1}
      format: {type: string}
      timezone: {type: [string, "null"]}
      rescale_pu:
        oneOf:
          - {type: "null"}
          - {type: array, items: {type: number, minimum: 0}, minItems: 2, maxItems: 2}
properties:
  run:
    type: object
    additionalProperties: false
    required: [names, scenarios_file]
    properties:
      names:
        type: array
        minItems: 1
        items: {type: string, pattern: "^[A-Za-z0-9][A-Za-z0-9_.-]*$"}
      scenarios_file: {type: string}
  tracking:
    type: object
    additionalProperties: false
    required: [enabled, tracking_uri, artifact_root, experiment, on_unreachable]
    properties:
      enabled: {type: boolean}
      tracking_uri: {type: string, minLength: 1}
      artifact_root: {type: string, minLength: 1}
      experiment: {type: string, minLength: 1}
      on_unreachable: {enum: [error, warn]}
  seed: {type: integer, minimum: 0, maximum: 4294967295}
  bases:
    type: object
    additionalProperties: false
    required: [s_base_kva, v_base_v, f_base_hz]
    properties:
      s_base_kva: {$ref: "#/$defs/positive"}
      v_base_v: {$ref: "#/$defs/positive"}
      f_base_hz: {$ref: "#/$defs/positive"}
  period:
    type: object
    additionalProperties: false
    required: [start, end, step_minutes]
    properties:
      start: {type: string}
      end: {type: string}
      step_minutes: {enum: [1, 5, 10, 15, 30, 60]}
  profiles:
    type: object
    additionalProperties: false
    required: [irradiance, load, max_gap_hours, gains]
    properties:
      irradiance:
        allOf:
          - {$ref: "#/$defs/profile_source"}
          - properties: {format: {enum: [plain, pvgis]}}
      load:
        allOf:
          - {$ref: "#/$defs/profile_source"}
          - required: [rescale_pu]
            properties: {format: {enum: [plain, entsoe]}}
      max_gap_hours: {type: integer, minimum: 0}
      gains:
        type: object
        additionalProperties: false
        required: [low, high]
        properties:
          low: {type: number}
          high: {type: number}
  pv:
    type: object
    additionalProperties: false
    required: [table, n_panels, cec_module, cec_cell_temperature_c]
    properties:
      table: {type: string}
      n_panels: {type: integer, minimum: 1}
      cec_module: {type: string}
      cec_cell_temperature_c: {type: number, minimum: -40, maximum: 90}
  network:
    type: object
    additionalProperties: false
    required: [loads, dg_buses, load_model]
    properties:
      loads:
        type: array
        minItems: 1
        items:
          type: object
          additionalProperties: false
          required: [bus, p_kw, q_kvar]
          properties:
            bus: {type: integer, minimum: 1, maximum: 18}
            p_kw: {$ref: "#/$defs/nonnegative"}
            q_kvar: {type: number}
      dg_buses:
        type: array
        minItems: 2
        uniqueItems: true
        items: {type: integer, minimum: 1, maximum: 18}
      load_model:
        type: object
        additionalProperties: false
        required: [a_p, a_q, k_pf, k_qf]
        properties:
          a_p: {type: number}
          a_q: {type: number}
          k_pf: {type: number}
          k_qf: {type: number}
  droop:
    type: object
    additionalProperties: false
    required: [m_p_rad_s_per_kw, n_q_v_per_kvar, v_n_pu]
    properties:
      m_p_rad_s_per_kw: {$ref: "#/$defs/positive"}
      n_q_v_per_kvar: {$ref: "#/$defs/positive"}
      v_n_pu: {type: number, minimum: 0.9, maximum: 1.1}
  power_flow:
    type: object
    additionalProperties: false
    required: [tolerance_pu, max_iterations]
    properties:
      tolerance_pu: {type: number, exclusiveMinimum: 0, maximum: 1.0e-4}
      max_iterations: {type: integer, minimum: 1, maximum: 200}
  battery:
    type: object
    additionalProperties: false
    required: [v_bat_v, capacity_ah, soc_initial_pct, soc_min_pct, soc_max_pct, dsoc_max_pct,
               eta_charge, eta_discharge, p_max_kw]
    properties:
      v_bat_v: {$ref: "#/$defs/positive"}
      capacity_ah: {$ref: "#/$defs/positive"}
      soc_initial_pct:
        type: array
        minItems: 2
        items: {type: number, minimum: 0, maximum: 100}
      soc_min_pct: {type: number, minimum: 0, maximum: 100}
      soc_max_pct: {type: number, minimum: 0, maximum: 100}
      dsoc_max_pct: {type: number, minimum: 0, maximum: 100}
      eta_charge: {type: number, exclusiveMinimum: 0, maximum: 1}
      eta_discharge: {type: number, exclusiveMinimum: 0, maximum: 1}
      p_max_kw: {$ref: "#/$defs/positive"}
  opf:
    type: object
    additionalProperties: false
    required: [f_min_pu, f_max_pu, v_min_pu, v_max_pu, sharing_error_max_pct,
               loss_max_frac_rated_load, fn_band, penalties, tie_break, linearisation, solver,
               days, label_check]
    properties:
      f_min_pu: {type: number, minimum: 0.5, maximum: 1.5}
      f_max_pu: {type: number, minimum: 0.5, maximum: 1.5}
      v_min_pu: {type: number, minimum: 0.5, maximum: 1.5}
      v_max_pu: {type: number, minimum: 0.5, maximum: 1.5}
      sharing_error_max_pct: {type: number, minimum: 0}
      loss_max_frac_rated_load: {type: number, minimum: 0}
      fn_band:
        type: object
        additionalProperties: false
        required: [low_pu, high_pu, steps, higher_load_lower_band]
        properties:
          low_pu: {type: number, minimum: 0.5, maximum: 1.5}
          high_pu: {type: number, minimum: 0.5, maximum: 1.5}
          steps:
            type: array
            minItems: 1
            uniqueItems: true
            items: {type: integer, minimum: 1, maximum: 1000}
          higher_load_lower_band: {type: boolean}
      penalties:
        type: object
        additionalProperties: false
        required: [curtailment_per_kw, shedding_per_kw]
        properties:
          curtailment_per_kw: {$ref: "#/$defs/positive"}
          shedding_per_kw: {$ref: "#/$defs/positive"}
      tie_break:
        type: object
        additionalProperties: false
        required: [kind, weight]
        properties:
          kind: {enum: [band_centre, power_sharing, none]}
          weight: {$ref: "#/$defs/nonnegative"}
      linearisation:
        type: object
        additionalProperties: false
        required: [max_iterations, tol_f_pu, tol_p_kw]
        properties:
          max_iterations: {type: integer, minimum: 1, maximum: 50}
          tol_f_pu: {$ref: "#/$defs/positive"}
          tol_p_kw: {$ref: "#/$defs/positive"}
      solver:
        type: object
        additionalProperties: false
        required: [random_seed, mip_rel_gap, mip_abs_gap, time_limit_s]
        properties:
          random_seed: {type: integer, minimum: 0, maximum: 2147483647}
          mip_rel_gap: {$ref: "#/$defs/nonnegative"}
          mip_abs_gap: {$ref: "#/$defs/nonnegative"}
          time_limit_s: {$ref: "#/$defs/positive"}
      days:
        type: object
        additionalProperties: false
        required: [start_deviation_tol_pct, soc_limit_margin_pct, prepass_loss_frac]
        properties:
          start_deviation_tol_pct: {$ref: "#/$defs/positive"}
          soc_limit_margin_pct: {$ref: "#/$defs/nonnegative"}
          prepass_loss_frac: {type: number, minimum: 0, maximum: 0.5}
      label_check:
        type: object
        additionalProperties: false
        required: [p_inv_tol_kw, f_tol_pu]
        properties:
          p_inv_tol_kw: {$ref: "#/$defs/positive"}
          f_tol_pu: {$ref: "#/$defs/positive"}
  figures:
    type: object
    additionalProperties: false
    required: [opf_steps]
    properties:
      opf_steps:
        type: array
        items: {type: integer, minimum: 1}
  learning:
    type: object
    additionalProperties: false
    required: [formulations, hidden, seeds, optimiser, max_epochs, max_fail, split, exclude,
               baselines, physics, paper_variant, fixed_point, best_decentral_K]
    properties:
      formulations:
        type: array
        minItems: 1
        uniqueItems: true
        items: {enum: [central, decentral, central-pset, decentral-pset]}
      hidden:
        type: array
        minItems: 1
        uniqueItems: true
        items: {type: integer, minimum: 1, maximum: 200}
      seeds:
        type: array
        minItems: 1
        uniqueItems: true
        items: {type: integer, minimum: 0, maximum: 2147483647}
      optimiser: {enum: [lm, adam]}
      max_epochs: {type: integer, minimum: 1, maximum: 100000}
      max_fail: {type: integer, minimum: 1, maximum: 1000}
      split:
        type: array
        minItems: 3
        maxItems: 3
        items: {$ref: "#/$defs/fraction"}
      exclude:
        type: object
        additionalProperties: false
        required: [shedding, curtailment, slack_tol_kw]
        properties:
          shedding: {type: boolean}
          curtailment: {type: boolean}
          slack_tol_kw: {$ref: "#/$defs/nonnegative"}
      baselines:
        type: array
        uniqueItems: true
        items: {enum: [linear, knn5]}
      physics:
        type: object
        additionalProperties: false
        required: [eps_v_pu, eps_f_pu, eps_sharing_pct, sharing_min_p_avg_kw]
        properties:
          eps_v_pu: {$ref: "#/$defs/positive"}
          eps_f_pu: {$ref: "#/$defs/positive"}
          eps_sharing_pct: {$ref: "#/$defs/positive"}
          sharing_min_p_avg_kw: {$ref: "#/$defs/nonnegative"}
      paper_variant:
        type: object
        additionalProperties: false
        required: [K, hidden, seed]
        properties:
          K: {type: integer, minimum: 1}
          hidden: {type: integer, minimum: 1}
          seed: {type: integer, minimum: 0}
      fixed_point:
        type: object
        additionalProperties: false
        required: [tol_pu, max_iter, fd_step_pu]
        properties:
          tol_pu: {$ref: "#/$defs/positive"}
          max_iter: {type: integer, minimum: 1, maximum: 10000}
          fd_step_pu: {$ref: "#/$defs/positive"}
      best_decentral_K: {type: integer, minimum: 1}
