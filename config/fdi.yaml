# NUIO fault detection and identification (eqs 10-23).
/**:
  ros__parameters:
    fdi_type: nuio                           # ours, or a plugin (package.module:Class or an installed entry point;
                                             # its parameters in a section plugin: docs/your_algorithm.md)
    threshold_deg: 5.0                       # chi of eq 23
    flag_policy: latched                     # latched (eq 23 once) | hysteresis | literal (eq 23 each sample)
    clear_threshold_deg: 2.5                 # hysteresis only: clear below this
    lipschitz_constant: 1.0                  # kappa: M passes only xi_1 = x2 (Lipschitz 1)
    output_error_decay_rate_per_s: 0.5586    # mu; the paper's printed L is C^+ (0.5586 I)
    lmi_margin: 1.0e-6                       # epsilon of the strict LMIs
    model:                                   # the observer's model (A, J give x3 = A P_L / J)
      inertia_kg_m2: 0.37
      displacement_m3_rad: 1.2e-4
