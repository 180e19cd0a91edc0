# EHRA and servo-valve, paper Table 1 (SI units), and the plant integrator.
/**:
  ros__parameters:
    inertia_kg_m2: 0.37                 # J
    displacement_m3_rad: 1.2e-4         # A
    viscous_friction_N_m_s_rad: 45.0    # B
    supply_pressure_Pa: 10.0e+6         # Ps = 10 MPa
    return_pressure_Pa: 0.1e+6          # Pr = 0.1 MPa
    bulk_modulus_Pa: 1.5e+9             # beta_e = 1.5e3 MPa
    valve_gain_m3_s_V_sqrtPa: 2.0e-8    # k_t
    nominal_leakage_m5_N_s: 1.8e-12     # C0
    # The paper gives no trapped volumes.  A vane actuator with A = 1.2e-4 m^3/rad and a
    # +-1 rad stroke holds A * 1 rad = 1.2e-4 m^3 per chamber at mid stroke; this puts the
    # hydraulic natural frequency at 986 rad/s (157 Hz).
    chamber_1_initial_volume_m3: 1.2e-4
    chamber_2_initial_volume_m3: 1.2e-4
    valve_saturation_V: 10.0
    # sqrt(dP) is replaced by a C1 laminar cubic below these drops (bounded Jacobian).
    valve_laminar_pressure_Pa: 1.0e+5
    leakage_laminar_pressure_Pa: 1.0e+3
    # Fixed RK4 sub-step; checked at start-up against the Jacobian's stiffness bound.
    integration_step_s: 1.0e-4
    initial_angle_rad: 0.0
    # Vane end stops at +-45 deg (inelastic), beyond the paper's +-30 deg working range and
    # inside the chambers' +-1 rad stroke: a runaway stops there, as on a real actuator.
    end_stop_angle_rad: 0.7853981633974483
