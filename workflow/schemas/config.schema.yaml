# JSON schema of config.yaml (and of each scenario after its overrides are merged).
# additionalProperties: false everywhere, so a misspelt key stops the run.
# Cross-field checks (f_min < f_max, ...) live in src/nnems/pipeline/config.py.
$schema: "https://json-schema.org/draft/2020-12/schema"
type: object
additionalProperties: false
required: [run, stages, tracking, seed, bases, period, profiles, pv, network, droop, power_flow, battery,
           opf, figures, learning, simulation]
$defs:
  positive: {type: number, exclusiveMinimum: 0}
  nonnegative: {type: number, minimum: 0}
  fraction: {type: number, minimum: 0, maximum: 1}
  # One value for every DG, or a list of one value per DG (the length is checked against
  # network.dg_buses by the cross-field rules).
  per_dg_positive:
    oneOf:
      - {type: number, exclusiveMinimum: 0}
      - {type: array, minItems: 1, items: {type: number, exclusiveMinimum: 0}}
  per_dg_soc:
    oneOf:
      - {type: number, minimum: 0, maximum: 100}
      - {type: array, minItems: 1, items: {type: number, minimum: 0, maximum: 100}}
  per_dg_irradiance:
    oneOf:
      - {type: number, minimum: 0}
      - {type: array, minItems: 1, items: {type: number, minimum: 0}}
  # A bus: its number (the paper's 1..18 on the CIGRE feeder, pandapower's index in a
  # pandapower network) or its name.
  bus:
    oneOf:
      - {type: integer, minimum: 0}
      - {type: string, minLength: 1}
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
    required: [names, scenarios_file, sweeps]
    properties:
      names:
        type: array
        items: {type: string, pattern: "^[A-Za-z0-9][A-Za-z0-9_.-]*$"}
      scenarios_file: {type: string}
      sweeps:
        type: array
        items: {type: string}
      # Not required: config.yaml holds the default, and configs built in code (tests) may
      # leave it out; the Snakefile reads it from config.yaml.
      sweep_warn_scenarios: {type: integer, minimum: 1}
  stages:
    type: array
    minItems: 1
    uniqueItems: true
    items: {enum: [inputs, opf, learning, simulation]}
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
    required: [irradiance, load, max_gap_hours, plausibility, gains]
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
      plausibility:
        type: object
        additionalProperties: false
        required: [max_robust_deviations, irradiance_min_peak_w_m2, load_pu_median_range, accept]
        properties:
          max_robust_deviations:
            type: object
            additionalProperties: false
            required: [irradiance, load]
            properties:
              irradiance: {type: number, exclusiveMinimum: 0}
              load: {type: number, exclusiveMinimum: 0}
          irradiance_min_peak_w_m2: {type: number, minimum: 0, maximum: 1400}
          load_pu_median_range:
            type: array
            items: {type: number, exclusiveMinimum: 0}
            minItems: 2
            maxItems: 2
          accept:
            type: array
            uniqueItems: true
            items: {enum: [irradiance, load]}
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
    required: [source, pandapower_json, loads, dg_buses, dg_rating_kva, load_model]
    properties:
      source: {enum: [cigre_lv_residential, pandapower_json]}
      pandapower_json: {type: [string, "null"], minLength: 1}
      loads:
        oneOf:
          - {type: "null"}
          - type: array
            minItems: 1
            items:
              type: object
              additionalProperties: false
              required: [bus, p_kw, q_kvar]
              properties:
                bus: {$ref: "#/$defs/bus"}
                p_kw: {$ref: "#/$defs/nonnegative"}
                q_kvar: {type: number}
      dg_buses:
        type: array
        minItems: 2
        uniqueItems: true
        items: {$ref: "#/$defs/bus"}
      dg_rating_kva: {$ref: "#/$defs/per_dg_positive"}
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
    required: [m_p_rad_s_per_kw, n_q_v_per_kvar, v_n_pu, rating_ref_kva]
    properties:
      m_p_rad_s_per_kw: {$ref: "#/$defs/positive"}
      n_q_v_per_kvar: {$ref: "#/$defs/positive"}
      v_n_pu: {type: number, minimum: 0.9, maximum: 1.1}
      rating_ref_kva: {$ref: "#/$defs/positive"}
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
      v_bat_v: {$ref: "#/$defs/per_dg_positive"}
      capacity_ah: {$ref: "#/$defs/per_dg_positive"}
      soc_initial_pct: {$ref: "#/$defs/per_dg_soc"}
      soc_min_pct: {type: number, minimum: 0, maximum: 100}
      soc_max_pct: {type: number, minimum: 0, maximum: 100}
      dsoc_max_pct: {type: number, minimum: 0, maximum: 100}
      eta_charge: {type: number, exclusiveMinimum: 0, maximum: 1}
      eta_discharge: {type: number, exclusiveMinimum: 0, maximum: 1}
      p_max_kw: {$ref: "#/$defs/per_dg_positive"}
  opf:
    type: object
    additionalProperties: false
    required: [f_min_pu, f_max_pu, v_min_pu, v_max_pu, sharing_error_max_pct,
               loss_max_frac_rated_load, fn_band, penalties, tie_break, linearisation, solver,
               days, label_check, envelope]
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
      envelope:
        type: object
        additionalProperties: false
        required: [samples, seed, load_pu, irradiance_max_w_m2, soc_pct]
        properties:
          samples: {type: integer, minimum: 0}
          seed: {type: integer, minimum: 0}
          load_pu:
            type: array
            items: {type: number, exclusiveMinimum: 0}
            minItems: 2
            maxItems: 2
          irradiance_max_w_m2:
            anyOf:
              - {type: "null"}
              - {type: number, exclusiveMinimum: 0}
          soc_pct: {type: number, minimum: 0, maximum: 100}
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
    required: [formulations, hidden, seeds, optimiser, max_epochs, max_fail, split, envelope,
               exclude, baselines, physics, paper_variant, fixed_point, best_decentral_K]
    properties:
      envelope: {type: boolean}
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
  simulation:
    type: object
    additionalProperties: false
    required: [dynamics, cases, controllers, metrics, month]
    properties:
      dynamics:
        type: object
        additionalProperties: false
        required: [omega_c_rad_s, tau_pv_s, dt_s, output_interval_s, method, network_tol_pu,
                   network_max_iter, n_panels]
        properties:
          omega_c_rad_s: {type: number, exclusiveMinimum: 0}
          tau_pv_s: {type: number, exclusiveMinimum: 0}
          dt_s: {type: number, exclusiveMinimum: 0}
          output_interval_s: {type: number, exclusiveMinimum: 0}
          method: {enum: [rk4, euler]}
          network_tol_pu: {type: number, exclusiveMinimum: 0}
          network_max_iter: {type: integer, minimum: 1}
          n_panels: {type: integer, minimum: 1}
      cases:
        type: object
        minProperties: 1
        propertyNames: {pattern: "^[a-z_]+$"}
        additionalProperties:
          type: object
          additionalProperties: false
          required: [duration_s, irr_w_m2, load_scale, soc_pct, f_n_pu, capacity_ah, events,
                     controllers, ems]
          properties:
            duration_s: {type: number, exclusiveMinimum: 0}
            irr_w_m2: {$ref: "#/$defs/per_dg_irradiance"}
            load_scale: {type: number, minimum: 0}
            soc_pct: {$ref: "#/$defs/per_dg_soc"}
            f_n_pu: {type: number, minimum: 0.9, maximum: 1.1}
            capacity_ah: {$ref: "#/$defs/per_dg_positive"}
            events:
              type: array
              items:
                oneOf:
                  - type: object
                    additionalProperties: false
                    required: [kind, t_s, dg, irr_w_m2]
                    properties:
                      kind: {const: irradiation}
                      t_s: {type: number, minimum: 0}
                      dg: {type: integer, minimum: 1}
                      irr_w_m2: {type: number, minimum: 0}
                  - type: object
                    additionalProperties: false
                    required: [kind, t_s, bus, p_kw, q_kvar]
                    properties:
                      kind: {const: load}
                      t_s: {type: number, minimum: 0}
                      bus: {$ref: "#/$defs/bus"}
                      p_kw: {type: number}
                      q_kvar: {type: number}
                  - type: object
                    additionalProperties: false
                    required: [kind, t_s]
                    properties:
                      kind: {const: enable}
                      t_s: {type: number, minimum: 0}
            controllers:
              type: array
              minItems: 1
              uniqueItems: true
              items: {enum: [fixed_droop, nn_central, nn_decentral, nn_decentral_best,
                             soc_adaptive_droop, opf]}
            ems: {enum: [nn_central, nn_decentral, nn_decentral_best, soc_adaptive_droop, opf]}
      controllers:
        type: object
        additionalProperties: false
        required: [ems, models, soc_adaptive_droop, opf]
        properties:
          ems:
            type: object
            additionalProperties: false
            required: [sample_period_s, delay_s, decentral_sample_period_s]
            properties:
              sample_period_s: {type: number, exclusiveMinimum: 0}
              delay_s: {type: number, minimum: 0}
              decentral_sample_period_s: {type: number, exclusiveMinimum: 0}
          models:
            type: object
            additionalProperties: false
            required: [nn_central, nn_decentral, nn_decentral_best]
            properties:
              nn_central: {type: string, minLength: 1}
              nn_decentral: {type: string, minLength: 1}
              nn_decentral_best: {type: string, minLength: 1}
          soc_adaptive_droop:
            type: object
            additionalProperties: false
            required: [k_soc_pu_per_pct, f_n_min_pu, f_n_max_pu]
            properties:
              k_soc_pu_per_pct: {type: number, minimum: 0}
              f_n_min_pu: {type: number, minimum: 0.9, maximum: 1.1}
              f_n_max_pu: {type: number, minimum: 0.9, maximum: 1.1}
          opf:
            type: object
            additionalProperties: false
            required: [steps, load_norm_pu, sample_period_s]
            properties:
              steps: {type: integer, minimum: 1}
              load_norm_pu: {type: number, exclusiveMinimum: 0}
              sample_period_s: {type: number, exclusiveMinimum: 0}
      metrics:
        type: object
        additionalProperties: false
        required: [before_window_s, settle_s, load_step_settle_s, final_window_s, loop_tol_pu,
                   target_reduction_pct]
        properties:
          before_window_s: {type: number, exclusiveMinimum: 0}
          settle_s: {type: number, minimum: 0}
          load_step_settle_s: {type: number, minimum: 0}
          final_window_s: {type: number, exclusiveMinimum: 0}
          loop_tol_pu: {type: number, exclusiveMinimum: 0}
          target_reduction_pct: {type: number, minimum: 0, maximum: 100}
      month:
        type: object
        additionalProperties: false
        required: [step_minutes, controllers, fixed_droop_f_n_pu, soc_ref_pct, opf_steps,
                   fixed_point, drift_target_pp]
        properties:
          step_minutes: {enum: [1, 5]}
          controllers:
            type: array
            minItems: 1
            uniqueItems: true
            items: {enum: [fixed_droop, nn_central, nn_decentral, nn_decentral_best,
                           soc_adaptive_droop, opf]}
          fixed_droop_f_n_pu: {type: number, minimum: 0.9, maximum: 1.1}
          soc_ref_pct: {type: number, minimum: 0, maximum: 100}
          opf_steps: {type: integer, minimum: 1}
          fixed_point:
            type: object
            additionalProperties: false
            required: [tol_pu, max_iter, fd_step_pu]
            properties:
              tol_pu: {type: number, exclusiveMinimum: 0}
              max_iter: {type: integer, minimum: 1}
              fd_step_pu: {type: number, exclusiveMinimum: 0}
          drift_target_pp: {type: number, minimum: 0}
