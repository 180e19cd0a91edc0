# Paper case study 3: sensor fault, mismatched disturbance and internal leakage.
name: case3
description: sensor fault from 4 s, disturbance from 2 s, leakage Ct = (1 - exp(-10 (t - 8))) 4.5e-10 from 8 s (eq 46)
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
leakage:
  onset_s: 8.0
  coefficient_m4_sqrtN_s: 4.5e-10
  growth_rate_per_s: 10.0
