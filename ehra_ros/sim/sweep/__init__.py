"""Monte Carlo sweep: randomised scenarios run vectorised in numpy (``ehra sweep``).

* ``scenarios``: reproducible random scenarios; each is an ordinary model ``Scenario`` plus the
  controller's (mismatched) model, so ``sim.runner.run`` can run any of them too.
* ``vectorised``: one step function on arrays of lanes (scenarios x controllers): plant RK4
  sub-steps, fault injector, NUIO and the controllers, equal to the scalar runner.
* ``study``: shards over a ``concurrent.futures`` executor, FDI and tracking metrics,
  CSV / PNG output and the summary table.
* ``cluster``: the same shards on a Dask cluster (the optional ``dask`` extra, imported there only).

Pure numerics: imports no ROS module.
"""
