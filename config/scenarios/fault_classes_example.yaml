# Example of the sensor-fault classes (ehra_ros.model.scenario, applied by ehra_ros.model.faults).
# Every fault section is optional; windows are [onset_s, onset_s + duration_s).  Angles in deg,
# pressures in MPa, times in s.  Run it: scripts/run_rig.sh --scenario fault_classes_example
name: fault_classes_example
description: case-1 reference with run-wide sensor noise and one of each sensor-fault class, one after another
duration_s: 20.0
reference:                      # q_d = 10 sin(t) deg, as in the paper's cases
  amplitude_deg: 10.0
  frequency_hz: 0.15915494309189535
  offset_deg: 0.0
sensor_noise:                   # white Gaussian noise on every sample of the run (these are the defaults)
  position_std_deg: 0.01
  velocity_std_deg_s: 0.1
  chamber_1_pressure_std_MPa: 0.05
  chamber_2_pressure_std_MPa: 0.05
  seed: 7                       # same seed, same measured samples (in-process and node graph alike)
position_stuck:                 # the angle repeats the reading of the window's first sample
  onset_s: 2.0
  duration_s: 0.5
position_bias:                  # the angle reads bias_deg too high over the window
  onset_s: 4.0
  duration_s: 2.0
  bias_deg: 8.0
position_noise_burst:           # extra white noise on the angle over the window (own generator)
  onset_s: 7.0
  duration_s: 1.0
  std_deg: 2.0
  seed: 7
sensor_dropout:                 # no new sample reaches the FDI and the controller
  onset_s: 9.0
  duration_s: 0.1
pressure_bias:                  # one chamber's pressure reads bias_MPa too high
  onset_s: 11.0
  duration_s: 2.0
  channel: chamber_2            # chamber_1 or chamber_2
  bias_MPa: 0.1
position_drift:                 # offset rate_deg_s * (t - onset) in the window, held afterwards
  onset_s: 14.0
  duration_s: 4.0
  rate_deg_s: 1.0
velocity_stuck:                 # the velocity repeats the reading of the window's first sample
  onset_s: 1.0
  duration_s: 0.3
velocity_bias:                  # the velocity reads bias_deg_s too high over the window
  onset_s: 3.0
  duration_s: 0.8
  bias_deg_s: 0.2
velocity_scale:                 # the velocity reads (1 + scale_error_percent / 100) times the true one
  onset_s: 6.2
  duration_s: 0.7
  scale_error_percent: -5.0
velocity_noise_burst:           # extra white noise on the velocity over the window (own generator)
  onset_s: 8.2
  duration_s: 0.6
  std_deg_s: 5.0
  seed: 7
velocity_dropout:               # only the velocity reads NaN over the window
  onset_s: 10.0
  duration_s: 0.3
