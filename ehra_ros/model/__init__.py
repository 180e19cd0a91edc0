"""The model: the rig's physics, faults, observer, controllers and metrics (pure numerics).

Nothing in this package imports ROS: it is usable and testable with numpy, PyYAML and
(for the observer design only) cvxpy.

* ``parameters`` (Table 1), ``rig`` (the run-wide parameters), ``config`` and ``yaml_files``
  (reading config/ and the user's files);
* ``plant`` (eqs. 1-9 and the servo-valve), ``faults`` and ``scenario`` (what a run injects),
  ``leakage_truth`` (the true leakage fault for the figures);
* ``observer`` and ``nuio_design`` (the NUIO, eqs. 10-23, and its LMI), ``isolation`` (ours:
  which sensor is faulty), ``controllers`` (eqs. 24-44, the baselines and ours), ``stability``;
* ``metrics`` and ``numerics`` (the paper's L2 and the summation order every twin shares).

``ehra_ros.sim`` runs these objects in-process; ``ehra_ros.nodes`` wraps the very same
objects in ROS nodes.
"""
