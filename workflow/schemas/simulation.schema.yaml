# JSON-schema fragment of the `simulation` section (the lead merges it under `properties:`
# of config.schema.yaml and adds `simulation` to `required`).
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
          irr_w_m2: {type: array, minItems: 2, items: {type: number, minimum: 0}}
          load_scale: {type: number, minimum: 0}
          soc_pct: {type: array, minItems: 2, items: {type: number, minimum: 0, maximum: 100}}
          f_n_pu: {type: number, minimum: 0.9, maximum: 1.1}
          capacity_ah: {type: number, exclusiveMinimum: 0}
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
                    bus: {type: integer, minimum: 1}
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
          required: [steps, load_norm_pu]
          properties:
            steps: {type: integer, minimum: 1}
            load_norm_pu: {type: number, exclusiveMinimum: 0}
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
