"""Simulation without ROS: the model's objects wired in-process, and the studies built on it.

* ``runner``: one closed-loop run (the graph's data flow, step by step, same floats as the graph);
* ``fault_study``, ``isolation_study``, ``robustness``: ``ehra faults``, ``ehra isolation`` and
  ``ehra robustness``;
* ``sweep``: the Monte Carlo sweep, with the lane (vectorised) twins of the model's objects.

Pure numerics: imports no ROS module.
"""
