"""The README's generated sections: every number a command produces is written by that command.

A section is the text between ``<!-- name:start -->`` and ``<!-- name:end -->`` in README.md or
one of the pages in docs/ (each section lives in exactly one of them; ``documents()`` lists them).
``ehra readme --update [NAME ...]`` rewrites sections from fresh runs, ``ehra readme --check``
regenerates them and reports every section whose text differs (test/test_readme.py runs the
check: the cheap sections in the default suite, the slow ones with EHRA_SLOW_TESTS=1).

Costs: ``cheap`` sections come from runs the default test suite makes anyway (the 1 ms paper
table is 15 in-process runs) or from linear algebra; ``slow`` ones from minutes of simulation
(robustness, fault classes, the 0.1 ms columns, the sweep); ``measured`` ones are timings of
this machine (``ehra bench``), rewritten only by their own command and never compared.

No ROS import here (the contract table is pure data).
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / 'README.md'
CASES = (1, 2, 3)
#: The NUIO-based controllers that switch at the threshold (eq 23): the paper's three.
THRESHOLD_SWITCHING = ('pidc', 'tsmc', 'abtsmc')
PAPER_SENSOR_FAULT_ONSET_S = 4.0


def markers(name: str) -> tuple[str, str]:
    return f'<!-- {name}:start -->', f'<!-- {name}:end -->'


def documents() -> list[Path]:
    """The README and the docs/ pages, where generated sections live."""
    return [README, *sorted((ROOT / 'docs').glob('*.md'))]


def document_with(start: str, readme: Path | None = None) -> Path:
    """``readme`` if given, else the one document holding the marker line ``start``."""
    if readme is not None:
        return readme
    holders = [path for path in documents() if start in path.read_text()]
    if len(holders) != 1:
        raise RuntimeError(f'{start} is in {len(holders)} of README.md and docs/*.md (expected exactly one: '
                           f'{", ".join(str(p.relative_to(ROOT)) for p in holders) or "none"})')
    return holders[0]


def read_section(name: str, readme: Path | None = None) -> str:
    """The body of section ``name`` (without the marker lines)."""
    start, end = markers(name)
    readme = document_with(start, readme)
    text = readme.read_text()
    if start not in text or end not in text:
        raise RuntimeError(f'{readme} has no {start} ... {end} section')
    return text.split(start, 1)[1].split(end, 1)[0].strip('\n')


def replace_between(body: str, start: str, end: str, readme: Path | None = None) -> Path:
    """Rewrite the part of ``readme`` (default: the document holding ``start``) between the
    marker lines ``start`` and ``end`` with ``body``; returns the document."""
    readme = document_with(start, readme)
    text = readme.read_text()
    if start not in text or end not in text:
        raise RuntimeError(f'{readme} has no {start} ... {end} section')
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    readme.write_text(f'{head}{start}\n{body.strip(chr(10))}\n{end}{tail}')
    return readme


def replace_section(name: str, body: str, readme: Path | None = None) -> Path:
    return replace_between(body, *markers(name), readme)


# --- the paper table ------------------------------------------------------------------------------

def _run_job(job):
    from ..model.config import load_rig_config, literal_paper_choices
    from ..sim.runner import run

    case, controller, period_s, literal = job
    config = load_rig_config(f'case{case}', controller, period_s)
    return run(literal_paper_choices(config) if literal else config)


def _metrics_job(job):
    return _run_job(job).metrics


def paper_table_runs(control_period_s: float | None = None, literal: bool = False, workers: int | None = None,
                     traces: bool = True) -> dict:
    """{(case, controller): RunResult (or RunMetrics without ``traces``)} of the paper cases, every
    controller, as `ehra sim --table` runs them (``literal``: the paper's open choices taken
    literally, the project before issue 13).  Over worker processes (spawned: safe from a process
    that runs ROS threads)."""
    from ..model.metrics import CONTROLLER_ORDER
    from ..sim.runner import map_runs

    jobs = [(case, controller, control_period_s, literal) for case in CASES for controller in CONTROLLER_ORDER]
    results = map_runs(_run_job if traces else _metrics_job, jobs, workers, start_method='spawn')
    return {(case, controller): result for (case, controller, _, _), result in zip(jobs, results)}


def switching_window_l2_deg(result) -> float:
    """The part of the 20 s L2 that the window from the sensor fault's onset to the first flag
    contributes: sqrt(sum of e^2 over the window / all samples) [deg]."""
    import numpy as np

    from ..model.parameters import DEG

    trace, detection = result.trace, result.metrics.detection_time_s
    t = trace['time_s']
    window = (t >= PAPER_SENSOR_FAULT_ONSET_S) & (t < (math.inf if detection is None else detection))
    error_deg = (trace['true_angle_rad'][window] - trace['reference_rad'][window]) / DEG
    return math.sqrt(float(np.sum(error_deg ** 2)) / len(t))


def _span(values, digits: int) -> str:
    low, high = f'{min(values):.{digits}f}', f'{max(values):.{digits}f}'
    return low if low == high else f'{low}-{high}'


def render_paper_table(runs: dict | None = None) -> str:
    """The 1 ms table of "Paper vs ours" and the sentences made of its numbers."""
    runs = runs if runs is not None else paper_table_runs()
    rows = ['| case | controller | paper L2 [deg] | ours L2 [deg] | rec [deg] | first flag [s] | flag rises '
            '| max \\|u\\| [V] |', '|---|---|---|---|---|---|---|---|']
    for (case, controller), result in runs.items():
        m = result.metrics
        name = f'{controller} (ours)' if m.paper_l2_error_deg is None else controller
        paper = '-' if m.paper_l2_error_deg is None else f'{m.paper_l2_error_deg:g}'
        rec = '-' if m.max_abs_error_after_recovery_deg is None else f'{m.max_abs_error_after_recovery_deg:.3f}'
        flag = 'never' if m.detection_time_s is None else f'{m.detection_time_s:.3f}'
        rows.append(f'| {case} | {name} | {paper} | {m.l2_error_deg:.3f} | {rec} | {flag} | {m.fault_flag_rises} '
                    f'| {m.max_abs_command_V:.2f} |')
    nuio = [r.metrics for (_, c), r in runs.items() if c != 'pid']
    detections = [m.detection_time_s for m in nuio if m.detection_time_s is not None]
    rises = sorted({m.fault_flag_rises for m in nuio})
    false_alarms = sum(r.metrics.false_alarms_before_onset for r in runs.values())
    windows = [switching_window_l2_deg(r) for (_, c), r in runs.items() if c in THRESHOLD_SWITCHING]
    flow = {case: r.metrics for (case, c), r in runs.items() if c == 'flow_ftc'}
    lines = ['\n'.join(rows), '',
             f'Generated by `ehra readme --update paper-table` (the runs of `ehra sim --table`).  '
             f'The NUIO-based controllers raise the flag {"/".join(map(str, rises))} time(s) per case, '
             f'first at {_span(detections, 3)} s; {false_alarms} false alarms before the onset.  '
             f'The window from the 4 s onset to the flag contributes {_span(windows, 2)} deg to the 20 s L2 of '
             f'PIDC, TSMC and ABTSMC.']
    if flow:
        lines[-1] += ('  flow_ftc: L2 ' + ', '.join(f'case {c} {m.l2_error_deg:.5f}' for c, m in flow.items())
                      + f' deg, max |u| {max(m.max_abs_command_V for m in flow.values()):.2f} V.')
    return '\n'.join(lines)


def render_paper_table_variants() -> str:
    """The paper table's other columns: before issue 13 (the paper's choices taken literally) at
    1 ms, and both at the paper's 0.1 ms."""
    columns = {'before, 1 ms': paper_table_runs(None, literal=True, traces=False),
               'before, 0.1 ms': paper_table_runs(1e-4, literal=True, traces=False),
               'ours, 0.1 ms': paper_table_runs(1e-4, traces=False)}
    header = '| case | controller | ' + ' | '.join(f'{name} [deg]' for name in columns) + ' |'
    rows = [header, '|---|---|' + '---|' * len(columns)]
    for key in next(iter(columns.values())):
        rows.append(f'| {key[0]} | {key[1]} | ' + ' | '.join(f'{column[key].l2_error_deg:.3f}'
                                                             for column in columns.values()) + ' |')
    return '\n'.join(rows)


def render_trapped_volumes() -> str:
    """L2 of each NUIO-based controller in each case for three trapped volumes V01 = V02."""
    from ..model.metrics import CONTROLLER_ORDER
    from ..sim.runner import map_runs

    volumes_m3 = (1.2e-4, 1.8e-4, 2.4e-4)
    controllers = [c for c in CONTROLLER_ORDER if c != 'pid']
    jobs = [(volume, case, controller) for volume in volumes_m3 for controller in controllers for case in CASES]
    results = dict(zip(jobs, map_runs(_trapped_volume_job, jobs, start_method='spawn')))
    lines = []
    for volume in volumes_m3:
        cells = '; '.join(f'{c.upper() if c != "flow_ftc" else c} '
                          + ' / '.join(f'{results[(volume, case, c)]:.3f}' for case in CASES) for c in controllers)
        mark = ' (ours)' if volume == 1.2e-4 else ''
        lines.append(f'  - V0 = {volume * 1e4:.1f}e-4 m³{mark}: {cells}')
    return '\n'.join(lines)


def _trapped_volume_job(job) -> float:
    from ..model.config import load_rig_config
    from ..sim.runner import run

    volume, case, controller = job
    config = load_rig_config(f'case{case}', controller)
    plant = dataclasses.replace(config.plant, chamber_1_initial_volume_m3=volume, chamber_2_initial_volume_m3=volume)
    model = dataclasses.replace(config.controller.model, chamber_1_initial_volume_m3=volume,
                                chamber_2_initial_volume_m3=volume)
    fdi_model = dataclasses.replace(config.fdi_model, chamber_1_initial_volume_m3=volume,
                                    chamber_2_initial_volume_m3=volume)
    config = dataclasses.replace(config, plant=plant, fdi_model=fdi_model,
                                 controller=dataclasses.replace(config.controller, model=model))
    return run(config).metrics.l2_error_deg


# --- flow_ftc's stability margins ------------------------------------------------------------------

MARGIN_DELAYS = (0, 1, 2, 3, 4)


def stability_margins() -> dict:
    """Gain margins of flow_ftc's sampled loop at the default period per computation delay, and
    the delay margin [periods], at the shipped gains (model.stability)."""
    from ..model import stability
    from ..model.config import load_rig_config

    config = load_rig_config()
    args = (config.plant, config.controller.model, config.controller.flow_ftc, config.control_period_s)
    return {'gain_margin': {delay: stability.gain_margin(*args, delay) for delay in MARGIN_DELAYS},
            'delay_margin_steps': stability.delay_margin_steps(*args)}


def render_stability_margins() -> str:
    margins = stability_margins()
    gains = ', '.join(f'{margin:.3g} with {delay} period{"s" if delay != 1 else ""}'
                      for delay, margin in margins['gain_margin'].items())
    return (f'Gain margins (the factor on kp and ki before the sampled loop goes unstable), by '
            f'computation delay: {gains}; at the shipped gains the loop stays stable with up to '
            f'{margins["delay_margin_steps"]} periods of computation delay (`ehra readme --update stability-margins`).')


# --- the studies --------------------------------------------------------------------------------

def render_faults() -> str:
    from ..sim.fault_study import markdown, run_fault_study

    return markdown(run_fault_study())


def render_robustness() -> str:
    from ..sim import robustness

    return robustness.format_markdown(robustness.run_study())  # the defaults of `ehra robustness`


SWEEP_README_SCENARIOS, SWEEP_README_SEED = 500, 1


def render_sensitivity() -> str:
    from ..sim import sensitivity

    return sensitivity.format_markdown(sensitivity.run_study())   # the defaults of `ehra sensitivity`


def render_sweep_summary() -> str:
    """`ehra sweep --scenarios 500 --seed 1` as printed, without its last line (the wall time of
    this machine)."""
    from ..sim.sweep.study import run_sweep, summary_table

    result = run_sweep(SWEEP_README_SCENARIOS, SWEEP_README_SEED, progress=False)
    lines = summary_table(result).rstrip('\n').split('\n')
    assert lines[-1].startswith('Simulated '), lines[-1]
    return '```\n' + '\n'.join(lines[:-1]).rstrip('\n') + '\n```'


def render_isolation() -> str:
    """`ehra isolation`: isolating_ftc against the targets of issue 15 (20 s and 600 s runs)."""
    from ..sim import isolation_study

    return isolation_study.markdown(isolation_study.run_study())


def render_contract() -> str:
    from ..ros import contract

    return contract.markdown_table()


def render_announcement_schema() -> str:
    from ..ros import contract

    return contract.schema_markdown()


# --- the suite's time (measured: rewritten by `ehra readme --suite-time LOG`, never compared) -------

_PART_LINE = re.compile(r'== tests: part 1 (?P<first>.+?) in (?P<first_s>\d+) s, part 2 (?P<second>.+?) in '
                        r'(?P<second_s>\d+) s')
_PYTEST_SUMMARY = re.compile(r'^=*\s*(?P<counts>(?:\d+ \w+(?:, )?)+) in [\d.]+s', re.MULTILINE)


def render_suite_time(log: str, date: str | None = None) -> str:
    """The suite-time block from a `.ci/run` log (scripts/test.sh's closing line and pytest's
    two summaries): tests run per part and the seconds each took."""
    import datetime

    # The suite's closing line is the log's last (.ci/run runs its slow tests before the suite),
    # and its two pytest summaries are the last two before it.
    part = ([None] + list(_PART_LINE.finditer(log)))[-1]
    summaries = [m.group('counts') for m in _PYTEST_SUMMARY.finditer(log[:part.start()] if part else log)]
    if part is None or len(summaries) < 2:
        raise ValueError('not the output of scripts/test.sh (its closing "== tests: part 1 ..." line and two '
                         'pytest summaries)')
    if part.group('first') != 'passed' or part.group('second') != 'passed':
        raise ValueError(f'the run did not pass (part 1 {part.group("first")}, part 2 {part.group("second")})')
    first_s, second_s = int(part.group('first_s')), int(part.group('second_s'))
    total = first_s + second_s
    date = date or datetime.date.today().isoformat()
    return (f'Measured in the last clean-clone `.ci/run` on 2 cores ({date}): part 1 ({summaries[-2]}) {first_s} s, '
            f'part 2, the timing tests ({summaries[-1]}) {second_s} s: {total // 60} min {total % 60} s of tests, '
            f'after about a minute of venv set-up.  Rewritten by `ehra readme --suite-time LOG`.')


@dataclass(frozen=True)
class Section:
    name: str
    cost: str            # 'cheap' | 'slow'
    render: Callable[[], str]
    command: str         # what a user runs to regenerate it alone


SECTIONS = {s.name: s for s in (
    Section('contract', 'cheap', render_contract, 'ehra contract --update-readme'),
    Section('announcement-schema', 'cheap', render_announcement_schema, 'ehra contract --update-readme'),
    Section('paper-table', 'cheap', render_paper_table, 'ehra readme --update paper-table'),
    Section('stability-margins', 'cheap', render_stability_margins, 'ehra readme --update stability-margins'),
    Section('paper-table-variants', 'slow', render_paper_table_variants, 'ehra readme --update paper-table-variants'),
    Section('trapped-volumes', 'slow', render_trapped_volumes, 'ehra readme --update trapped-volumes'),
    Section('faults', 'slow', render_faults, 'ehra faults --update-readme'),
    Section('robustness', 'slow', render_robustness, 'ehra robustness --update-readme'),
    Section('sensitivity', 'slow', render_sensitivity, 'ehra sensitivity --update-readme'),
    Section('sweep-summary', 'slow', render_sweep_summary, 'ehra readme --update sweep-summary'),
    Section('isolation', 'slow', render_isolation, 'ehra isolation --update-readme'),
)}


def difference(name: str, fresh: str, readme: Path | None = None) -> str:
    """'' when the section ``name`` (in the README or its docs page) equals ``fresh``, else a unified diff."""
    document = document_with(markers(name)[0], readme)
    current = read_section(name, document)
    if current == fresh.strip('\n'):
        return ''
    where = document.relative_to(ROOT) if document.is_relative_to(ROOT) else document
    return '\n'.join(difflib.unified_diff(current.split('\n'), fresh.strip('\n').split('\n'),
                                          f'{where} ({name})', f'fresh ({name})', lineterm=''))
