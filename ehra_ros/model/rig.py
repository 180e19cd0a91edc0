"""The run-wide parameters of config/rig.yaml, defined once: every graph node declares them
(ehra_ros.ros.contract re-exports them), the model's config loader and rig_check read them.
No import: cheap for every tool."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RigParameter:
    """One run-wide parameter of config/rig.yaml (every graph node declares it)."""
    name: str
    default: object
    description: str
    minimum: float | None = None
    maximum: float | None = None


#: Plant stepping modes (the plant's ``mode`` parameter, run_rig.sh --mode).
RUN_MODES = ('lockstep', 'realtime')
CONTROL_PERIOD_RANGE_S = (1.0e-5, 0.1)
DURATION_MAX_S = 3600.0
RIG_PARAMETERS: tuple[RigParameter, ...] = (
    RigParameter('control_period_s', 0.001, 'control period T [s]; a whole multiple of the plant step',
                 *CONTROL_PERIOD_RANGE_S),
    RigParameter('scenario', 'case3', 'scenario name in config/scenarios/ or path to a scenario YAML'),
    RigParameter('recording', True, 'a recorder is part of the graph: wait for it before stepping'),
    RigParameter('duration_s', 0.0, "run length [s]; 0 = the scenario's duration_s", 0.0, DURATION_MAX_S),
)
