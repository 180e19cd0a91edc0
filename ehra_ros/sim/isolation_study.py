"""The targets of issue 15 for isolating_ftc, measured (`ehra isolation`).

Realistic = robustness.study_config: white seeded sensor noise at the SensorNoiseSpec
defaults, a one-period computation delay and the controller's model of J, B, beta_e, k_t,
C0 at a corner of robustness.CORNERS (the plant keeps Table 1); one gain set.  Runs are
in-process (sim.runner), over worker processes:
  - the paper cases ideal (their config) and realistic at every corner;
  - each sensor-fault class alone on the case-1 reference, onset 5 s, the section defaults
    (the position classes, eq 7 with case 1's parameters, and the velocity classes), at the
    corners in CLASS_CORNERS; fault-free at every corner for the false alarms;
  - long runs (LONG_RUN_S, 600 s): fault-free for flow_ftc and isolating_ftc, and the
    lasting velocity faults (bias, gain error, stuck until the end) for isolating_ftc; the
    error's RMS over the 20 s after the onset against that over the last 100 s says whether
    it grows.
The isolation of each run comes from model.isolation.isolation_report on the trace's
``sensor_isolation`` (what /ehra/fdi/isolation carries in the graph).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..model.isolation import format_isolation_report, isolation_report
from ..model.parameters import DEG
from .robustness import CASES, CORNERS, FAULT_FREE, study_config
from ..model.scenario import FAULT_SECTIONS, VELOCITY_FAULT_SECTIONS, scenario_from_dict

CONTROLLER = 'isolating_ftc'
BASELINE = 'flow_ftc'
CLASS_ONSET_S = 5.0
POSITION_CLASSES = ('sensor_fault', 'position_stuck', 'position_drift', 'position_bias', 'position_noise_burst',
                    'sensor_dropout')
CLASSES = (*POSITION_CLASSES, *VELOCITY_FAULT_SECTIONS)
CLASS_CORNERS = ('nominal', 'k_t -20%', 'J+ B- beta+ k_t- C0+', 'J- B+ beta- k_t+ C0-')
LONG_RUN_S = 600.0
#: Velocity faults that last to the end of a long run (the transient ones cannot grow).
LASTING_VELOCITY_CLASSES = ('velocity_bias', 'velocity_scale', 'velocity_stuck')
EARLY_WINDOW_S, LATE_WINDOW_S = 20.0, 100.0
TRACE_EVERY = 100              # long runs: one trace sample in this many steps for the figure
README_START, README_END = '<!-- isolation:start -->', '<!-- isolation:end -->'


def run_config(case: str, controller: str, corner: str, fault_class: str | None = None,
               duration_s: float | None = None, realistic: bool = True, lasting: bool = False):
    """The RigConfig of one study run (``fault_class``: that section alone on the case-1 reference)."""
    from ..model.config import load_rig_config

    if realistic:
        config = study_config(case, controller, corner)
    else:
        config = load_rig_config(case, controller)
    scenario = config.scenario.to_dict()
    if fault_class is not None:
        eq7 = scenario.get('sensor_fault')
        for name in FAULT_SECTIONS:
            if name != 'sensor_noise':
                scenario.pop(name, None)
        spec = dict(eq7) if fault_class == 'sensor_fault' else dataclasses.asdict(FAULT_SECTIONS[fault_class]())
        spec['onset_s'] = CLASS_ONSET_S
        if lasting and 'duration_s' in spec:
            spec['duration_s'] = (duration_s or scenario['duration_s']) - CLASS_ONSET_S
        scenario[fault_class] = spec
        scenario['name'] = f'case1_{fault_class}'
    if duration_s is not None:
        scenario['duration_s'] = duration_s
    return dataclasses.replace(config, scenario=scenario_from_dict(scenario, f'{case} (isolation study)'))


def run_one(job) -> dict:
    """One run: job = (kind, case, controller, corner, fault_class, duration_s, realistic, lasting)."""
    from .runner import run

    kind, case, controller, corner, fault_class, duration_s, realistic, lasting = job
    config = run_config(case, controller, corner, fault_class, duration_s, realistic, lasting)
    result = run(config)
    trace, m = result.trace, result.metrics
    error_deg = (trace['true_angle_rad'] - trace['reference_rad']) / DEG
    time_s = trace['time_s']
    report = isolation_report(time_s, trace['sensor_isolation'], config.scenario.to_dict())
    onset = CLASS_ONSET_S if fault_class is not None else 0.0
    early = (time_s >= onset) & (time_s < onset + EARLY_WINDOW_S)
    late = time_s >= time_s[-1] - LATE_WINDOW_S
    row = {'kind': kind, 'case': case, 'controller': controller, 'corner': corner, 'fault_class': fault_class,
           'duration_s': m.duration_s, 'l2_error_deg': m.l2_error_deg, 'max_abs_command_V': m.max_abs_command_V,
           'isolation': report,
           'early_rms_deg': float(np.sqrt(np.mean(error_deg[early] ** 2))) if early.any() else math.nan,
           'late_rms_deg': float(np.sqrt(np.mean(error_deg[late] ** 2)))}
    if kind == 'long':
        row['trace_time_s'] = time_s[::TRACE_EVERY].tolist()
        row['trace_error_deg'] = error_deg[::TRACE_EVERY].tolist()
    return row


def jobs(long_runs: bool = True) -> list[tuple]:
    cases = [c for c in CASES if c != FAULT_FREE]
    out = [('ideal', case, CONTROLLER, 'nominal', None, None, False, False) for case in cases]
    out += [('realistic', case, CONTROLLER, corner, None, None, True, False) for case in CASES for corner in CORNERS]
    out += [('class', 'case1', CONTROLLER, corner, fault_class, None, True, False)
            for fault_class in CLASSES for corner in CLASS_CORNERS]
    if long_runs:
        out += [('long', FAULT_FREE, controller, 'nominal', None, LONG_RUN_S, True, False)
                for controller in (BASELINE, CONTROLLER)]
        out += [('long', 'case1', CONTROLLER, 'nominal', fault_class, LONG_RUN_S, True, True)
                for fault_class in LASTING_VELOCITY_CLASSES]
    return out


def run_study(long_runs: bool = True, workers: int | None = None, progress=None) -> list[dict]:
    from .runner import map_runs

    return map_runs(run_one, jobs(long_runs), workers, progress)


def _first_fault(row: dict) -> dict | None:
    faults = row['isolation']['faults']
    return faults[0] if faults else None


def targets(rows: list[dict]) -> list[tuple[str, str, bool | None]]:
    """(target, measured, met) of the issue's targets that the rows measure."""
    by = lambda kind: [r for r in rows if r['kind'] == kind]  # noqa: E731
    out = []
    ideal = by('ideal')
    if ideal:
        worst = max(r['l2_error_deg'] for r in ideal)
        out.append(('paper cases 1-3 ideal: L2 <= 0.01 deg', f'{worst:.4f} deg (worst case)', worst <= 0.01))
    real = [r for r in by('realistic') if r['case'] != FAULT_FREE]
    if real:
        worst = max(real, key=lambda r: r['l2_error_deg'])
        out.append(('paper cases 1-3 realistic, every corner: L2 <= 0.01 deg',
                    f'{worst["l2_error_deg"]:.4f} deg (worst: {worst["case"]}, {worst["corner"]})',
                    worst['l2_error_deg'] <= 0.01))
    free = [r for r in by('realistic') if r['case'] == FAULT_FREE]
    if free:
        worst = max(r['l2_error_deg'] for r in free)
        out.append(('fault-free (case 3 without its sensor fault) realistic, 20 s: L2 <= 0.01 deg',
                    f'{worst:.4f} deg (worst corner)', worst <= 0.01))
    for r in by('long'):
        if r['fault_class'] is None:
            met = r['l2_error_deg'] <= 0.01 if r['controller'] == CONTROLLER else None
            out.append((f'600 s fault-free realistic ({r["controller"]}): L2 <= 0.01 deg',
                        f'{r["l2_error_deg"]:.4f} deg; last 100 s RMS {r["late_rms_deg"]:.4f}', met))
        else:
            grows = r['late_rms_deg'] > max(2.0 * r['early_rms_deg'], 0.01)
            out.append((f'600 s {r["fault_class"]} from 5 s: no growth of the error',
                        f'RMS 5-25 s {r["early_rms_deg"]:.4f}, last 100 s {r["late_rms_deg"]:.4f}, '
                        f'L2 {r["l2_error_deg"]:.4f} deg', not grows))
    classes = by('class')
    for fault_class in CLASSES:
        of = [r for r in classes if r['fault_class'] == fault_class]
        if not of:
            continue
        worst = max(of, key=lambda r: r['l2_error_deg'])
        out.append((f'{fault_class} realistic, {len(of)} corners: L2 <= 0.02 deg over 20 s',
                    f'{worst["l2_error_deg"]:.4f} deg (worst: {worst["corner"]})', worst['l2_error_deg'] <= 0.02))
    eq7 = [f for r in by('realistic') + by('ideal') + [r for r in classes if r['fault_class'] == 'sensor_fault']
           for f in r['isolation']['faults'] if f['fault'] == 'sensor_fault']
    if eq7:
        latencies = [f['latency_s'] for f in eq7]
        worst = max(math.inf if v is None else v for v in latencies)
        out.append(('eq-7 fault detected within 50 ms of its onset', f'{1e3 * worst:.1f} ms (worst of {len(eq7)} runs)',
                    worst <= 0.05))
    isolated = [f for r in rows for f in r['isolation']['faults']]
    if isolated:
        wrong = [f for f in isolated if not f['correct']]
        out.append(('the right sensor isolated every time', f'{len(isolated) - len(wrong)} of {len(isolated)} '
                    'faults' + (f' (wrong: {", ".join(sorted({f["fault"] for f in wrong}))})' if wrong else ''),
                    not wrong))
    free_runs = [r for r in rows if not r['isolation']['faults'] and r['fault_class'] is None]
    alarms = sum(r['isolation']['false_alarms'] for r in rows)
    out.append(('no false alarm (every run, outside its sensor faults)',
                f'{alarms} in {len(rows)} runs ({len(free_runs)} without a sensor fault)', alarms == 0))
    return out


def markdown(rows: list[dict]) -> str:
    """The targets table and the per-class table (README section)."""
    lines = ['Measured by `ehra isolation` (in-process; realistic = sensor noise at the defaults, seed 1, a '
             'one-period computation delay, the controller-model corners of `ehra robustness`).', '',
             '| target | measured | met |', '|---|---|---|']
    for target, measured, met in targets(rows):
        lines.append(f'| {target} | {measured} | {"-" if met is None else "yes" if met else "**no**"} |')
    classes = [r for r in rows if r['kind'] == 'class']
    if classes:
        corners = [c for c in CLASS_CORNERS if any(r['corner'] == c for r in classes)]
        lines += ['', 'Each class alone on the case-1 reference from 5 s (section defaults; eq 7 with case 1\'s '
                  'parameters), realistic: true-angle L2 over 20 s [deg] per corner; detection latency and the '
                  'isolated sensor at the nominal corner.', '',
                  '| class | ' + ' | '.join(corners) + ' | detected after [ms] | isolated |',
                  '|---|' + '---|' * (len(corners) + 2)]
        for fault_class in CLASSES:
            of = {r['corner']: r for r in classes if r['fault_class'] == fault_class}
            if not of:
                continue
            nominal = _first_fault(of.get('nominal', next(iter(of.values()))))
            latency = '-' if nominal is None or nominal['latency_s'] is None else f'{1e3 * nominal["latency_s"]:.0f}'
            isolated = '-' if nominal is None else (nominal['isolated'] or 'no') + (
                '' if nominal['correct'] else ' (wrong)')
            lines.append(f'| `{fault_class}` | ' + ' | '.join(
                f'{of[c]["l2_error_deg"]:.4f}' if c in of else '-' for c in corners) + f' | {latency} | {isolated} |')
    return '\n'.join(lines)


def long_run_traces(rows: list[dict]) -> dict:
    """controller -> (time s, angle error deg, L2 deg) of the 600 s fault-free realistic runs
    (for ``offline.figures.long_run_error_figure``)."""
    runs = [r for r in rows if r['kind'] == 'long' and r['fault_class'] is None]
    return {r['controller']: (np.array(r['trace_time_s']), np.array(r['trace_error_deg']), r['l2_error_deg'])
            for r in runs}


def text_reports(rows: list[dict]) -> str:
    """Each run's isolation report (for the log)."""
    return '\n'.join(f'{r["kind"]} {r["case"]} {r["controller"]} {r["corner"]} {r["fault_class"] or ""}:\n'
                     + format_isolation_report(r['isolation']) for r in rows)
