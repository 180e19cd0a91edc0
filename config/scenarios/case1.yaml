# Paper case study 1: position-sensor fault only.
name: case1
description: position-sensor fault from 4 s (eq 7, k_s = 1, zeta = 10 + sin(pi t) deg/s)
duration_s: 20.0
reference:               # q_d = 10 sin(t) deg
  amplitude_deg: 10.0
  frequency_hz: 0.15915494309189535   # 1 rad/s
  offset_deg: 0.0
sensor_fault:
  onset_s: 4.0
  decay_rate_per_s: 1.0
  zeta_offset_deg_s: 10.0
  zeta_amplitude_deg_s: 1.0
  zeta_frequency_hz: 0.5              # sin(pi t)
