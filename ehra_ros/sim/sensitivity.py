"""Model-sensitivity study: every controller against one controller-model parameter at a time.

Each parameter of the controller's model that the robustness study mistunes (J, B, beta_e, k_t,
C0; the plant keeps Table 1) is scaled by every factor of ``FACTORS`` while the others stay
exact, and every controller runs paper case 1 and the fault-free case (case 3 without its
sensor fault) under two conditions: ``ideal`` (no sensor noise, no computation delay) and
``realistic`` (the scenario's default sensor noise, seeded, and a one-period delay).  A run
reports its L2 of the true angle error and whether the vane reached an end stop.

The runs go through the vectorised lanes (``sim.sweep.vectorised.run_lanes``, which compute the
scalar runner's metrics, test_sweep): one lane per (parameter, factor) point, the exact model
once, so a (case, condition) pair is one vectorised run.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from ..model.controllers import CONTROLLER_TYPES
from ..model.metrics import controller_rank
from ..model.parameters import MISMATCHED_MODEL_FIELDS, mistuned_model
from .robustness import FAULT_FREE, StudyConditions, study_config

#: Controller-model factors (controller's value / plant's value): 0.8-1.2 in steps of 0.05, and
#: 1 % steps next to the exact model, where k_t's boundary lies.
FACTORS = (0.8, 0.85, 0.9, 0.95, 0.98, 0.99, 1.0, 1.01, 1.02, 1.05, 1.1, 1.15, 1.2)
#: Model field -> the symbol the tables and the figure print.
PARAMETER_SYMBOLS = {'inertia_kg_m2': 'J', 'viscous_friction_N_m_s_rad': 'B', 'bulk_modulus_Pa': 'beta_e',
                     'valve_gain_m3_s_V_sqrtPa': 'k_t', 'nominal_leakage_m5_N_s': 'C0'}
PARAMETERS = tuple(PARAMETER_SYMBOLS[name] for name in MISMATCHED_MODEL_FIELDS)
CASES = ('case1', FAULT_FREE)
CONDITIONS = {
    'ideal': StudyConditions(fraction=0.0, delay_steps=0, noise_seed=None),
    'realistic': StudyConditions(fraction=0.0, delay_steps=1, noise_seed=1),
}
FIELD_OF_SYMBOL = {symbol: name for name, symbol in PARAMETER_SYMBOLS.items()}
#: Controllers of the study beyond the configured ones: name -> (controller type, the
#: BacksteppingParameters it changes).  abtsmc_adaptive_gain: the ABTSMC with its on-line
#: estimate of the input-gain factor (ours, not in the paper).
VARIANTS = {'abtsmc_adaptive_gain': ('abtsmc', {'input_gain_learning_rate': 1.0e-6})}
CONTROLLERS = (*CONTROLLER_TYPES, *VARIANTS)


def controller_order(name: str) -> tuple:
    """Sort key: the configured controllers in their usual order, a variant after its type."""
    kind = VARIANTS[name][0] if name in VARIANTS else name
    return controller_rank(kind), name in VARIANTS, name


@dataclass(frozen=True)
class SensitivityRow:
    case: str
    condition: str                 # a key of CONDITIONS
    controller: str
    parameter: str                 # a PARAMETERS symbol
    factor: float                  # controller-model value / plant value
    l2_error_deg: float            # nan when the run was not finite
    end_stop: bool                 # the true angle reached an end stop


def _points(parameters, factors) -> list[tuple[str | None, float]]:
    """The lanes of one run: the exact model once, then every (parameter, factor != 1)."""
    return [(None, 1.0)] + [(p, f) for p in parameters for f in factors if f != 1.0]


def run_group(job) -> list[SensitivityRow]:
    """One (case, condition): every point on every controller, one vectorised run."""
    from ..model.nuio_design import cached_design
    from .sweep.scenarios import NO_SENSOR_FAULT, SweepScenario
    from .sweep.vectorised import run_lanes

    case, condition, controllers, parameters, factors, duration_s = job
    base = study_config(case, controllers[0], 'nominal', CONDITIONS[condition])
    scenario = base.scenario if duration_s is None else dataclasses.replace(base.scenario, duration_s=duration_s)
    base = dataclasses.replace(base, scenario=scenario)
    points = _points(parameters, factors)
    lanes = [SweepScenario(index=i, seed=0, fault_class='sensor_fault' if case != FAULT_FREE else NO_SENSOR_FAULT,
                           fault_free=False, scenario=scenario,
                           controller_model=base.controller.model if p is None else
                           mistuned_model(base.controller.model, [(FIELD_OF_SYMBOL[p], f)]),
                           model_factors=() if p is None else ((FIELD_OF_SYMBOL[p], f),))
             for i, (p, f) in enumerate(points)]
    design = cached_design(base.nuio_design)
    # One vectorised run for the configured controllers, one per variant (its own gains).
    runs = [(tuple(c for c in controllers if c not in VARIANTS), base)]
    for name in (c for c in controllers if c in VARIANTS):
        kind, changes = VARIANTS[name]
        gains = dataclasses.replace(base.controller.backstepping, **changes)
        runs.append(((kind,), dataclasses.replace(base, controller=dataclasses.replace(base.controller,
                                                                                       backstepping=gains)), name))
    stop = base.plant.end_stop_angle_rad
    rows = []
    for kinds, config, *label in runs:
        if not kinds:
            continue
        result = run_lanes(lanes, kinds, config, design)
        for s, index in enumerate(result.scenario_indices):
            parameter, factor = points[int(index)]
            for c, kind in enumerate(kinds):
                m = {name: float(values[s, c]) for name, values in result.metrics.items()}
                end_stop = m['min_angle_rad'] <= -stop or m['max_angle_rad'] >= stop
                l2 = m['l2_error_deg'] if m['finite'] else math.nan
                for p in (parameters if parameter is None else (parameter,)):
                    rows.append(SensitivityRow(case, condition, label[0] if label else kind, p, factor, l2,
                                               bool(end_stop)))
    return rows


def run_study(cases=CASES, conditions=tuple(CONDITIONS), controllers=CONTROLLERS, parameters=PARAMETERS,
              factors=FACTORS, duration_s: float | None = None, workers: int | None = None,
              progress=None) -> list[SensitivityRow]:
    """Every (case, condition) group over worker processes; rows sorted by case, condition,
    controller, parameter and factor.  ``duration_s`` None: the scenario's own (20 s)."""
    unknown = [p for p in parameters if p not in PARAMETERS] + [c for c in conditions if c not in CONDITIONS]
    if unknown:
        raise ValueError(f'unknown parameter(s) or condition(s) {unknown}; known: {list(PARAMETERS)}, '
                         f'{list(CONDITIONS)}')
    from .runner import map_runs

    jobs = [(case, condition, tuple(controllers), tuple(parameters), tuple(factors), duration_s)
            for case in cases for condition in conditions]
    rows = [row for group in map_runs(run_group, jobs, workers, progress) for row in group]
    order = {name: i for i, name in enumerate(PARAMETERS)}
    return sorted(rows, key=lambda r: (CASES.index(r.case) if r.case in CASES else len(CASES), r.case,
                                       list(CONDITIONS).index(r.condition), controller_order(r.controller),
                                       order[r.parameter], r.factor))


def _cell(row: SensitivityRow) -> str:
    if not math.isfinite(row.l2_error_deg):
        return 'diverged'
    value = f'{row.l2_error_deg:.1f}' if row.l2_error_deg >= 10.0 else f'{row.l2_error_deg:#.3g}'
    return f'**{value} S**' if row.end_stop else value


def format_markdown(rows: list[SensitivityRow]) -> str:
    """One table per (case, condition): a line per controller and parameter, L2 [deg] per factor
    (bold with S: the vane reached an end stop)."""
    factors = sorted({r.factor for r in rows})
    by_key = {(r.case, r.condition, r.controller, r.parameter, r.factor): r for r in rows}
    blocks = []
    for case in dict.fromkeys(r.case for r in rows):
        for condition in dict.fromkeys(r.condition for r in rows if r.case == case):
            lines = [f'{case}, {condition} ({describe_condition(condition)}): L2 [deg] against the controller-model '
                     f'factor',
                     '',
                     '| controller | parameter | ' + ' | '.join(f'x{f:g}' for f in factors) + ' |',
                     '|---|---|' + '---:|' * len(factors)]
            pairs = dict.fromkeys((r.controller, r.parameter) for r in rows if (r.case, r.condition) == (case, condition))
            for controller, parameter in pairs:
                cells = [by_key.get((case, condition, controller, parameter, f)) for f in factors]
                lines.append(f'| {controller} | {parameter} | '
                             + ' | '.join('-' if r is None else _cell(r) for r in cells) + ' |')
            blocks.append('\n'.join(lines))
    stops = sum(r.end_stop for r in rows)
    blocks.append(f'**S**: the vane reached an end stop ({stops} of {len(rows)} cells).  Per controller, over all '
                  'the tables (a factor is listed if a run of any case or condition stopped there):\n\n'
                  + '\n'.join(f'- {line}' for line in summary_lines(rows)))
    return '\n\n'.join(blocks)


def _factors(values) -> str:
    values = sorted(values)
    return ', '.join(f'x{f:g}' for f in values) if values else 'none'


def summary_lines(rows: list[SensitivityRow]) -> list[str]:
    """Per controller: the factors at which a run reached a stop, per parameter that caused one,
    and the largest change of L2 against the exact model's that the other parameters caused."""
    exact = {(r.case, r.condition, r.controller): r.l2_error_deg for r in rows if r.factor == 1.0}
    lines = []
    for controller in sorted({r.controller for r in rows}, key=controller_order):
        own = [r for r in rows if r.controller == controller]
        stopping = {p: {r.factor for r in own if r.parameter == p and r.end_stop} for p in PARAMETERS}
        stopping = {p: f for p, f in stopping.items() if f}
        ratios = [(max(r.l2_error_deg / e, e / r.l2_error_deg), r.parameter) for r in own
                  if r.parameter not in stopping and not r.end_stop
                  and math.isfinite(r.l2_error_deg) and r.l2_error_deg > 0.0
                  and (e := exact.get((r.case, r.condition, controller), math.nan)) > 0.0]
        parts = [f'stops at {p} {_factors(f)}' for p, f in stopping.items()] or ['no stop']
        if ratios:
            ratio, parameter = max(ratios)
            others = ', '.join(p for p in dict.fromkeys(r.parameter for r in own) if p not in stopping)
            parts.append(f'{others} change its L2 by at most x{ratio:.2f} ({parameter})')
        lines.append(f'{controller}: ' + '; '.join(parts))
    return lines


def describe_condition(condition: str) -> str:
    c = CONDITIONS[condition]
    noise = 'no sensor noise' if c.noise_seed is None else f'sensor noise (seed {c.noise_seed})'
    delay = 'no delay' if c.delay_steps == 0 else f'{c.delay_steps}-period delay'
    return f'{noise}, {delay}'


def first_stop_factor(rows: list[SensitivityRow], case: str, condition: str, controller: str, parameter: str,
                      below: bool = True) -> float | None:
    """The factor nearest 1 on one side (``below``: < 1) at which the run reached a stop."""
    side = [r for r in rows if (r.case, r.condition, r.controller, r.parameter) == (case, condition, controller,
                                                                                   parameter)
            and (r.factor < 1.0 if below else r.factor > 1.0) and r.end_stop]
    if not side:
        return None
    return (max if below else min)(r.factor for r in side)


README_START, README_END = '<!-- sensitivity:start -->', '<!-- sensitivity:end -->'
