"""Tracking and FDI metrics of a run, from time series (in-process runs and bags alike).

The paper's L2[e] = sqrt((1/T) integral e^2 dt) of the TRUE angle error in degrees; with
samples every T_s over a duration T = n T_s this is the RMS of the samples.

Recovery quality: ``max_abs_error_after_recovery_deg`` is the largest true-angle error from
detection + RECOVERY_DELAY_S to the end (None when nothing was detected): the switch to
x_hat_1 costs every NUIO-based controller the same pre-detection window, what differs is
how it settles afterwards.  ``fault_flag_rises`` counts the flag's rising edges over the run.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .parameters import DEG

# Paper Sec. IV.B, L2[e] in deg (the text calls them IAE in places; the formula is L2).
PAPER_L2_DEG = {
    1: {'pid': 8.56, 'pidc': 0.43, 'tsmc': 0.28, 'abtsmc': 0.24},
    2: {'pid': 8.6, 'pidc': 0.46, 'tsmc': 0.32, 'abtsmc': 0.24},
    3: {'pid': 8.8, 'pidc': 0.49, 'tsmc': 0.82, 'abtsmc': 0.25},
}

RECOVERY_DELAY_S = 1.0   # recovery is judged from detection + this to the end [s]


@dataclass
class RunMetrics:
    case: int | None
    controller: str
    l2_error_deg: float
    paper_l2_error_deg: float | None
    iae_deg_s: float
    max_abs_error_deg: float
    detection_time_s: float | None
    false_alarms_before_onset: int
    fault_estimate_rmse_deg: float | None
    max_abs_command_V: float
    duration_s: float
    samples: int
    fault_flag_rises: int = 0
    max_abs_error_after_recovery_deg: float | None = None

    def to_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()}


# Row order of every table: the paper's (baselines first, its proposed controller last), then ours.
CONTROLLER_ORDER = ('pid', 'pidc', 'tsmc', 'abtsmc', 'flow_ftc')  # flow_ftc: ours, beyond the paper


def controller_rank(controller: str) -> int:
    """Position of a controller in CONTROLLER_ORDER (unknown ones last)."""
    return CONTROLLER_ORDER.index(controller) if controller in CONTROLLER_ORDER else len(CONTROLLER_ORDER)


def table_order(metrics: 'RunMetrics') -> tuple:
    """Sort key of the cross-case table: case, then pid, pidc, tsmc, abtsmc (as `ehra sim --table`)."""
    return (metrics.case if metrics.case is not None else 1_000_000, controller_rank(metrics.controller),
            metrics.controller)


def case_number(name: str) -> int | None:
    digits = ''.join(ch for ch in name if ch.isdigit())
    return int(digits) if name.startswith('case') and digits else None


def compute_metrics(*, time_s, true_angle_rad, reference_rad, command_V, fault_flag, fault_estimate_rad,
                    true_sensor_fault_rad, sample_period_s: float, sensor_fault_onset_s: float | None,
                    scenario_name: str, controller: str) -> RunMetrics:
    t = np.asarray(time_s, dtype=float)
    error_deg = (np.asarray(true_angle_rad) - np.asarray(reference_rad)) / DEG
    flag = np.asarray(fault_flag, dtype=bool)
    n = len(t)
    onset = sensor_fault_onset_s
    if onset is None:
        detection, false_alarms = (float(t[flag][0]) if flag.any() else None), int(flag.sum() > 0)
        rmse = None
    else:
        after = t >= onset
        detected_after = flag & after
        detection = float(t[detected_after][0]) if detected_after.any() else None
        false_alarms = _rising_edges(flag & ~after)
        estimate_error = (np.asarray(fault_estimate_rad) - np.asarray(true_sensor_fault_rad))[after] / DEG
        rmse = float(np.sqrt(np.mean(estimate_error ** 2))) if estimate_error.size else None
    case = case_number(scenario_name)
    recovered = t >= detection + RECOVERY_DELAY_S if detection is not None else np.zeros(n, dtype=bool)
    return RunMetrics(
        case=case, controller=controller,
        l2_error_deg=float(np.sqrt(np.mean(error_deg ** 2))),
        paper_l2_error_deg=PAPER_L2_DEG.get(case, {}).get(controller),
        iae_deg_s=float(np.sum(np.abs(error_deg)) * sample_period_s),
        max_abs_error_deg=float(np.max(np.abs(error_deg))),
        detection_time_s=detection, false_alarms_before_onset=false_alarms,
        fault_estimate_rmse_deg=rmse,
        max_abs_command_V=float(np.max(np.abs(np.asarray(command_V)))),
        duration_s=float(n * sample_period_s), samples=n,
        fault_flag_rises=_rising_edges(flag),
        max_abs_error_after_recovery_deg=float(np.max(np.abs(error_deg[recovered]))) if recovered.any() else None)


def _rising_edges(flag: np.ndarray) -> int:
    if flag.size == 0:
        return 0
    return int(flag[0]) + int(np.count_nonzero(flag[1:] & ~flag[:-1]))


def _optional(value, spec: str) -> str:
    return '-' if value is None else format(value, spec)


def _detection_text(r: RunMetrics) -> str:
    return 'never' if r.detection_time_s is None else f'{r.detection_time_s:.3f}'


#: (title, width, text of a run) per column; every column right-aligned to its width.
_MAIN_COLUMNS = (
    ('L2 [deg]', 9, lambda r: f'{r.l2_error_deg:.4g}'),
    ('paper', 7, lambda r: _optional(r.paper_l2_error_deg, '.2f')),
    ('IAE [deg s]', 11, lambda r: f'{r.iae_deg_s:.3f}'),
    ('max|e| [deg]', 12, lambda r: f'{r.max_abs_error_deg:.3f}'),
    ('detect [s]', 10, _detection_text),
    ('max|e| rec [deg]', 16, lambda r: _optional(r.max_abs_error_after_recovery_deg, '.3f')),
    ('max|u| [V]', 10, lambda r: f'{r.max_abs_command_V:.2f}'),
)
_FDI_COLUMNS = (
    ('detect [s]', 10, _detection_text),
    ('false alarms', 12, lambda r: f'{r.false_alarms_before_onset:d}'),
    ('flag rises', 10, lambda r: f'{r.fault_flag_rises:d}'),
    ('f_s_hat RMSE [deg]', 18, lambda r: _optional(r.fault_estimate_rmse_deg, '.4f')),
    ('duration [s]', 12, lambda r: f'{r.duration_s:.3f}'),
    ('samples', 8, lambda r: f'{r.samples:d}'),
)


def format_table(rows: list[RunMetrics]) -> str:
    """Text table: one row per run, our L2 beside the paper's."""
    return _run_table(_MAIN_COLUMNS, rows)


def format_fdi_table(rows: list[RunMetrics]) -> str:
    """The FDI metrics the main table leaves out: detection, false alarms, f_s estimate RMSE."""
    return _run_table(_FDI_COLUMNS, rows)


def _run_table(columns, rows: list[RunMetrics]) -> str:
    """Header, rule, and per run its case and controller followed by ``columns``."""
    label = max([10, *(len(r.controller) for r in rows)])  # an external node's label may be longer
    header = f'{"case":>4} {"controller":<{label}} ' + ' '.join(f'{title:>{width}}' for title, width, _ in columns)
    lines = [header, '-' * len(header)]
    for r in rows:
        cells = ' '.join(f'{text(r):>{width}}' for _, width, text in columns)
        lines.append(f'{r.case if r.case is not None else "-":>4} {r.controller:<{label}} {cells}')
    return '\n'.join(lines)
