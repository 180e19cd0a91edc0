# Controllers: the paper's abtsmc (default), tsmc, pidc, pid (eqs 24-44), and flow_ftc, isolating_ftc (ours).
# controller_type may also name a plugin (package.module:Class or an installed entry point; its parameters
# in a section plugin: docs/your_algorithm.md).
/**:
  ros__parameters:
    controller_type: abtsmc
    invalid_input_hold_s: 0.02            # NaN/inf input: hold last command this long, then 0 V
    computation_delay_steps: 0            # command of sample k applied at sample k + this (control periods)
    backstepping:
      position_error_gain_per_s: 15.0       # k1
      velocity_error_gain_per_s: 50.0       # k2
      surface_gain: 6.0                     # Lambda
      surface_exponent: 0.7777777777777778  # alpha = 7/9
      reaching_exponent: 0.7142857142857143 # nu = 5/7
      reaching_power_gain: 50.0             # lambda
      reaching_linear_gain_per_s: 50.0      # rho
      singularity_band_rad_s: 1.0e-3        # Lambda_s (not given in the paper)
      rbf_learning_rate: 500.0              # Gamma1
      rbf_weight_decay: 1.0e-4              # lambda1 (paper: 0.1; see BacksteppingParameters)
      rbf_width_deg: 15.0                   # r_j
      rbf_centres_deg: [-20.0, -10.0, 0.0, 10.0, 20.0]            # angle parts of c_j
      rbf_velocity_centres_deg_s: [-20.0, -10.0, 0.0, 10.0, 20.0] # velocity parts of c_j
      rbf_centre_layout: grid               # every pair | diagonal (paper: c_j = (c, c), c = -30..30 step 10)
      leakage_learning_rate: 1500.0         # Gamma2
      max_leakage_coefficient: 4.5e-10      # Ct bound behind the projection limits (eq 40)
      max_load_pressure_Pa: 2.0e+5          # |P_L| bound behind them (paper's literal: Ps - Pr = 9.9e+6)
      input_gain_learning_rate: 0.0         # gamma_g: on-line input-gain estimate of the ABTSMC (ours; 0: off; 1.0e-6: docs/model_sensitivity.md)
      min_input_gain_factor: 0.7            # ... its projection bounds on theta_hat
      max_input_gain_factor: 1.5
      virtual_control_derivative: nominal   # x2' model in the virtual controls' derivatives: nominal | with_disturbance_estimate (+ d_hat)
    flow_ftc:                               # ours, not in the paper (model.controllers.FlowFtc)
      position_error_gain_per_s: 50.0       # k_p: velocity demand per rad of position error
      position_integral_gain_per_s2: 400.0  # k_i
    isolation:                              # isolating_ftc's estimator (ours, model.isolation; the law is flow_ftc's)
      position_noise_std_deg: 0.01          # sigma_p the tests assume (the sensor_noise default)
      velocity_noise_std_deg_s: 0.1         # sigma_v
      cusum_reference_sigmas: 1.0           # kappa
      cusum_threshold_sigmas: 12.0          # h
      flow_gain: 0.02                       # K_f: encoder gain of the flow-law filter
      flow_uncertainty_fraction: 0.005      # isolation referee: relative flow-law uncertainty
      flow_uncertainty_rate_deg_s: 0.03     # ... and its absolute rate
      isolation_margin_sigmas: 3.0
      isolation_timeout_s: 2.0
      return_hold_s: 1.0
      return_band_sigmas: 5.0
      switch_time_constant_s: 0.05          # bumpless switching
      calibration_time_s: 2.0               # flow-law calibration memory
      flow_track_error_std_deg: 0.015       # sigma_f: encoder isolated, the flow law weighed against the velocity random walk
      flow_track_gate_sigmas: 4.0           # ... and dropped once it departs from the velocity integral
      velocity_noise_ratio: 50.0            # alarm: the velocity is noisy once mean (v_k - 2 v_k-1 + v_k-2)^2 > this x 6 sigma_v^2
      velocity_noise_time_s: 0.5            # ... that mean's memory
    pid:
      proportional_gain_V_rad: 50.0         # kp
      integral_gain_V_rad_s: 10.0           # ki
      derivative_gain_V_s_rad: 1.3          # kd
      derivative_source: velocity           # de/dt = q_dot_d - q_dot (velocity) | error_difference (backward)
    model:                                  # the controller's model of the rig (Table 1)
      inertia_kg_m2: 0.37
      displacement_m3_rad: 1.2e-4
      viscous_friction_N_m_s_rad: 45.0
      supply_pressure_Pa: 10.0e+6
      return_pressure_Pa: 0.1e+6
      bulk_modulus_Pa: 1.5e+9
      valve_gain_m3_s_V_sqrtPa: 2.0e-8
      nominal_leakage_m5_N_s: 1.8e-12
      chamber_1_initial_volume_m3: 1.2e-4
      chamber_2_initial_volume_m3: 1.2e-4
      valve_saturation_V: 10.0
      valve_laminar_pressure_Pa: 1.0e+5
