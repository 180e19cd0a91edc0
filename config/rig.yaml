# Run-wide parameters, read by every node (and by the in-process runner).
/**:
  ros__parameters:
    use_sim_time: true
    # Control period T [s]: a whole multiple of plant.integration_step_s.
    # 1 ms is a typical rig rate; the paper simulates at 1e-4 s (also supported).
    control_period_s: 0.001
    # Scenario: a name in config/scenarios/ (case1, case2, case3) or a path to a YAML file.
    scenario: case3
    # Run length [s]; 0 = the scenario's duration_s.
    duration_s: 0.0
    # A recorder is part of the graph: every node waits until it subscribes before stepping.
    recording: true
