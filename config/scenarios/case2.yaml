# Paper case study 2: position-sensor fault and mismatched disturbance.
name: case2
description: sensor fault from 4 s; disturbance d = 5 q_dot + 1.5 sign(q_dot) rad/s^2 from 2 s (eq 45)
duration_s: 20.0
reference:
  amplitude_deg: 10.0
  frequency_hz: 0.15915494309189535
  offset_deg: 0.0
sensor_fault:
  onset_s: 4.0
  decay_rate_per_s: 1.0
  zeta_offset_deg_s: 10.0
  zeta_amplitude_deg_s: 1.0
  zeta_frequency_hz: 0.5
disturbance:
  onset_s: 2.0
  viscous_gain_per_s: 5.0
  coulomb_rad_s2: 1.5
