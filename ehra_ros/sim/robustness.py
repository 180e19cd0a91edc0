"""Robustness study: the controllers under what a real rig adds (issue 7).

Every run of the study has, on top of the paper case:
  - white, seeded sensor noise (the scenario's ``sensor_noise`` section with its default
    standard deviations: position 0.01 deg, velocity 0.1 deg/s, pressures 0.05 MPa),
  - a one-period computation delay (``computation_delay_steps`` = 1),
  - an error of +-``fraction`` in the controller's model of J, B, beta_e, k_t and C0
    (the plant keeps Table 1), at the corners listed in ``CORNERS``.
One set of gains for everything (config/controller.yaml): nothing is tuned per case or corner.
The fault-free runs (case 3's disturbance and leakage, no sensor fault) count false alarms.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from dataclasses import dataclass

from typing import TYPE_CHECKING

from ..model.controllers import CONTROLLER_TYPES
from ..model.metrics import controller_rank
from ..model.plugins import run_label
from ..model.parameters import MISMATCHED_MODEL_FIELDS, ConfigError, mistuned_model
from ..model.scenario import scenario_from_dict

if TYPE_CHECKING:
    from ..model.config import RigConfig

# Corner name -> sign of the error of (J, B, beta_e, k_t, C0) in the controller's model, in
# the order of MISMATCHED_MODEL_FIELDS.
CORNERS = {
    'nominal': (0, 0, 0, 0, 0),
    'all +20%': (1, 1, 1, 1, 1),
    'all -20%': (-1, -1, -1, -1, -1),
    'k_t -20%': (0, 0, 0, -1, 0),
    'J+ B- beta+ k_t- C0+': (1, -1, 1, -1, 1),
    'J- B+ beta- k_t+ C0-': (-1, 1, -1, 1, -1),
}
FAULT_FREE = 'fault-free'  # case 3 without its sensor fault: any flag is a false alarm
CASES = ('case1', 'case2', 'case3', FAULT_FREE)


@dataclass(frozen=True)
class StudyConditions:
    fraction: float = 0.2          # relative model error at a corner (0.2 = 20 %)
    delay_steps: int = 1           # computation delay [control periods]
    noise_seed: int | None = 1     # None: no sensor noise
    control_period_s: float | None = None  # None: rig.yaml's
    duration_s: float | None = None        # None: the case's own
    fdi_type: str | None = None            # None: fdi.yaml's (nuio)
    config_dir: str | None = None          # None: config/

    def __post_init__(self):
        if not 0.0 <= self.fraction < 1.0:
            raise ConfigError(f'model-error fraction {self.fraction!r} is out of range; allowed [0, 1)')


@dataclass
class RobustnessRow:
    case: str
    controller: str
    corner: str
    l2_error_deg: float            # inf when the run diverged
    max_abs_command_V: float
    detection_time_s: float | None
    false_alarms: int              # flags before the sensor-fault onset, or any flag when fault-free
    note: str = ''


def study_config(case: str, controller: str, corner: str, conditions: StudyConditions = StudyConditions(),
                 directory=None) -> RigConfig:
    """The RigConfig of one study run (scenario, delay and mistuned controller model)."""
    from ..model.config import load_rig_config     # here, not at import: the cli builds its parser from CASES/CORNERS

    directory = directory or (Path(conditions.config_dir) if conditions.config_dir else None)
    base = load_rig_config('case3' if case == FAULT_FREE else case, controller, conditions.control_period_s,
                           directory, conditions.fdi_type)
    scenario = base.scenario.to_dict()
    if case == FAULT_FREE:
        scenario.pop('sensor_fault', None)
        scenario['name'] = FAULT_FREE
        scenario['description'] = 'case 3 without the sensor fault (disturbance and leakage only)'
    if conditions.noise_seed is not None:
        scenario['sensor_noise'] = {'seed': int(conditions.noise_seed)}
    if conditions.duration_s is not None:
        scenario['duration_s'] = conditions.duration_s
    signs = CORNERS[corner]
    model = mistuned_model(base.controller.model, ((name, 1.0 + sign * conditions.fraction)
                                                   for name, sign in zip(MISMATCHED_MODEL_FIELDS, signs)))
    controller_config = dataclasses.replace(base.controller, model=model,
                                            computation_delay_steps=conditions.delay_steps)
    return dataclasses.replace(base, scenario=scenario_from_dict(scenario, f'{case} (robustness study)'),
                               controller=controller_config)


def run_one(job) -> RobustnessRow:
    from .runner import run

    case, controller, corner, conditions = job
    config = study_config(case, controller, corner, conditions)
    try:
        m = run(config).metrics
    except ConfigError:
        raise  # a bad setting is an error, not a result
    except ValueError as exc:  # a non-finite command: the loop went unstable
        return RobustnessRow(case, run_label(controller, config.fdi_type), corner, math.inf, math.nan, None, 0,
                             f'diverged: {exc}')
    return RobustnessRow(case, m.controller, corner, m.l2_error_deg, m.max_abs_command_V, m.detection_time_s,
                         m.false_alarms_before_onset)


def run_study(cases=CASES, controllers=CONTROLLER_TYPES, corners=tuple(CORNERS),
              conditions: StudyConditions = StudyConditions(), workers: int | None = None,
              progress=None) -> list[RobustnessRow]:
    """All (case, controller, corner) runs, over worker processes; rows in job order."""
    unknown = [c for c in corners if c not in CORNERS]
    if unknown:
        raise ValueError(f'unknown corner(s) {unknown}; known: {list(CORNERS)}')
    from .runner import map_runs

    jobs = [(case, controller, corner, conditions) for controller in controllers for corner in corners
            for case in cases]
    return map_runs(run_one, jobs, workers, progress)


RUNAWAY_DEG = 90.0  # an L2 above this means the vane ran away (the plant has no angle end stop)


def _l2(value: float) -> str:
    if not math.isfinite(value):
        return 'diverged'
    return f'{value:.0f} (runaway)' if value > RUNAWAY_DEG else f'{value:.4f}'


def format_markdown(rows: list[RobustnessRow]) -> str:
    """One line per controller and corner: L2 [deg] per case, max |u|, false alarms."""
    cases = [c for c in CASES if any(r.case == c for r in rows)]
    by_key = {(r.controller, r.corner, r.case): r for r in rows}
    controllers = sorted({r.controller for r in rows}, key=controller_rank)
    corners = [c for c in CORNERS if any(r.corner == c for r in rows)]
    header = ('| controller | model error (J, B, beta_e, k_t, C0) | '
              + ' | '.join(f'{c} L2 [deg]' for c in cases) + ' | max \\|u\\| [V] | false alarms |')
    lines = [header, '|' + '---|' * (len(cases) + 4)]
    for controller in controllers:
        for corner in corners:
            cells = [by_key.get((controller, corner, c)) for c in cases]
            present = [r for r in cells if r is not None]
            max_u = max((r.max_abs_command_V for r in present if math.isfinite(r.max_abs_command_V)), default=math.nan)
            alarms = sum(r.false_alarms for r in present)
            lines.append(f'| {controller} | {corner} | '
                         + ' | '.join('-' if r is None else _l2(r.l2_error_deg) for r in cells)
                         + f' | {max_u:.2f} | {alarms} |')
    return '\n'.join(lines)


def worst_l2_deg(rows: list[RobustnessRow], controller: str) -> float:
    """The largest L2 [deg] of a controller over every case and corner in ``rows``."""
    return max(r.l2_error_deg for r in rows if r.controller == controller)


README_START, README_END = '<!-- robustness:start -->', '<!-- robustness:end -->'
