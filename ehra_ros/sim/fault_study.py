"""How the NUIO and every controller respond to each sensor-fault class (`ehra faults`).

Each class runs in-process on the case-1 reference (its reference and duration, none of
its faults), alone, with the defaults of its scenario section and its onset at case 1's
sensor-fault onset (the run-wide ``sensor_noise`` has no onset: it acts from 0 s), for
every controller in ``CONTROLLER_TYPES``; a fault-free run is the baseline.  Per run:
the NUIO's first flag at or after the onset, the share of samples flagged after it, the
peak |f_s_hat| after it and the RMSE of f_s_hat against the true position-sensor fault
(measured minus true angle without the noise, ``TrueFaults.sensor_fault_rad``), the
true-angle L2 over the whole run and max |u|.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..model.config import RigConfig, load_rig_config
from ..model.controllers import CONTROLLER_TYPES
from ..model.metrics import controller_rank
from ..model.parameters import DEG
from .runner import map_runs, metrics_of, run
from ..model.scenario import FAULT_SECTIONS, VELOCITY_FAULT_SECTIONS, Scenario

BASE_SCENARIO = 'case1'
BASELINE = 'none'
#: The classes studied, in table order (all sensor-side sections the paper does not use).
STUDY_CLASSES = ('position_stuck', 'position_drift', 'position_bias', 'position_noise_burst', 'sensor_dropout',
                 'pressure_bias', *VELOCITY_FAULT_SECTIONS, 'sensor_noise')
README_START, README_END = '<!-- faults:start -->', '<!-- faults:end -->'


def study_controllers() -> tuple[str, ...]:
    """Every controller type, in the tables' order (the paper's first, any newer ones after)."""
    return tuple(sorted(CONTROLLER_TYPES, key=lambda c: (controller_rank(c), CONTROLLER_TYPES.index(c))))


def study_config(fault_class: str, controller: str, duration_s: float | None = None) -> RigConfig:
    """The rig configuration of one study run: case-1 reference, only ``fault_class`` injected."""
    if fault_class != BASELINE and fault_class not in FAULT_SECTIONS:
        raise ValueError(f'unknown fault class {fault_class!r}; choose one of {", ".join(STUDY_CLASSES)}')
    config = load_rig_config(BASE_SCENARIO, controller)
    base = config.scenario
    sections = {}
    if fault_class != BASELINE:
        spec = FAULT_SECTIONS[fault_class]()
        if hasattr(spec, 'onset_s'):
            spec = dataclasses.replace(spec, onset_s=base.sensor_fault.onset_s)
        sections[fault_class] = spec
    scenario = Scenario(name=f'{base.name}_{fault_class}', duration_s=base.duration_s if duration_s is None
                        else duration_s, reference=base.reference,
                        description=f'{base.name} reference, {fault_class} only', **sections)
    return dataclasses.replace(config, scenario=scenario)


def onset_of(scenario: Scenario, fault_class: str) -> float:
    """Onset of the class [s]; 0 for the run-wide noise and the baseline."""
    spec = getattr(scenario, fault_class, None) if fault_class != BASELINE else None
    return float(getattr(spec, 'onset_s', 0.0))


def run_one(job) -> dict:
    """One study run; ``job`` = (fault_class, controller, duration_s or None)."""
    fault_class, controller, duration_s = job
    config = study_config(fault_class, controller, duration_s)
    trace = run(config).trace
    onset = onset_of(config.scenario, fault_class)
    metrics = metrics_of(config, trace, sensor_fault_onset_s=onset)   # counted from this class's onset
    after = trace['time_s'] >= onset
    estimate_deg = trace['fault_estimate_rad'][after] / DEG
    finite = all(bool(np.all(np.isfinite(trace[k]))) for k in ('true_angle_rad', 'command_V', 'fault_estimate_rad'))
    return {'fault_class': fault_class, 'controller': controller, 'onset_s': onset,
            'detection_time_s': metrics.detection_time_s,
            'false_alarms_before_onset': metrics.false_alarms_before_onset,
            'flagged_after_onset_percent': float(100.0 * np.mean(trace['fault_flag'][after])),
            'flagged_at_end': bool(trace['fault_flag'][-1]),
            'peak_abs_fault_estimate_deg': float(np.max(np.abs(estimate_deg))),
            'fault_estimate_rmse_deg': metrics.fault_estimate_rmse_deg,
            'l2_error_deg': metrics.l2_error_deg, 'max_abs_error_deg': metrics.max_abs_error_deg,
            'max_abs_command_V': metrics.max_abs_command_V, 'finite': finite,
            'duration_s': metrics.duration_s}


def run_fault_study(classes=None, controllers=None, duration_s: float | None = None,
                    workers: int | None = None) -> dict:
    """Run the study; returns the specs used and one result dict per (class, controller)."""
    classes = tuple(classes) if classes is not None else (BASELINE, *STUDY_CLASSES)
    controllers = tuple(controllers) if controllers is not None else study_controllers()
    jobs = [(c, k, duration_s) for c in classes for k in controllers]
    rows = map_runs(run_one, jobs, workers)
    scenarios = {c: study_config(c, controllers[0], duration_s).scenario for c in classes}
    return {'base_scenario': BASE_SCENARIO, 'controllers': list(controllers), 'classes': list(classes),
            'duration_s': next(iter(scenarios.values())).duration_s,
            'specs': {c: (dataclasses.asdict(getattr(s, c)) if c != BASELINE else {}) for c, s in scenarios.items()},
            'runs': rows}


def _span(values, fmt: str, none: str = 'never') -> str:
    """'a' if all runs agree, else 'min-max'; runs without a value (None) are counted as ``none``."""
    numbers = [v for v in values if v is not None]
    if not numbers:
        return none
    low, high = format(min(numbers), fmt), format(max(numbers), fmt)
    text = low if low == high else f'{low}-{high}'
    missing = len(values) - len(numbers)
    return text + (f' ({none} for {missing} of {len(values)})' if missing else '')


def _spec_text(spec: dict) -> str:
    return ', '.join(f'{k} {v:g}' if isinstance(v, float) else f'{k} {v}' for k, v in spec.items()) or 'no fault'


def markdown(result: dict) -> str:
    """The README table: one row per class; flag and f_s_hat over the controllers (min-max)."""
    controllers = result['controllers']
    by_class = {}
    for row in result['runs']:
        by_class.setdefault(row['fault_class'], []).append(row)
    lines = [f'Measured by `ehra faults` (in-process, {result["base_scenario"]} reference, '
             f'{result["duration_s"]:g} s, one class at a time with its section defaults).  NUIO columns: '
             'min-max over the controllers, after the onset; f_s_hat error: RMSE of f_s_hat against the true '
             'position-sensor fault.  Controller cells: true-angle L2 [deg] / max |u| [V].', '',
             '| class (parameters) | NUIO first flag [s] | flagged after onset [%] | peak \\|f_s_hat\\| [deg] '
             '| f_s_hat error [deg] | ' + ' | '.join(controllers) + ' |',
             '|---|---|---|---|---|' + '---|' * len(controllers)]
    for fault_class in result['classes']:
        rows = by_class[fault_class]
        cells = {r['controller']: f'{r["l2_error_deg"]:.4f} / {r["max_abs_command_V"]:.2f}' for r in rows}
        lines.append(
            f'| `{fault_class}` ({_spec_text(result["specs"][fault_class])}) '
            f'| {_span([r["detection_time_s"] for r in rows], ".3f")} '
            f'| {_span([r["flagged_after_onset_percent"] for r in rows], ".1f")} '
            f'| {_span([r["peak_abs_fault_estimate_deg"] for r in rows], ".3f")} '
            f'| {_span([r["fault_estimate_rmse_deg"] for r in rows], ".3f", "-")} '
            '| ' + ' | '.join(cells.get(c, '-') for c in controllers) + ' |')
    return '\n'.join(lines)


def all_finite(result: dict) -> bool:
    return all(r['finite'] and math.isfinite(r['l2_error_deg']) for r in result['runs'])
