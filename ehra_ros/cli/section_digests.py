"""Digests of the slow generated sections: the same code on a smaller run, pinned.

A slow section (a study of minutes) is regenerated and compared with its page only with
EHRA_SLOW_TESTS=1.  Its digest runs the same study code (the same configuration builders, laws,
metrics and formatters) on a few short runs, in seconds, and its text is pinned in
``test/fixtures/section_digests/<name>.txt``: a change of a law, a gain or a metric that would
move the section moves its digest too, and the default suite (test_readme) fails on it.
``ehra readme --update SECTION`` rewrites a slow section and its digest together;
``ehra readme --update-digests`` the digests alone.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from .readme_sections import ROOT

DIGEST_DIR = ROOT / 'test' / 'fixtures' / 'section_digests'


def _short(config, duration_s: float):
    return dataclasses.replace(config, scenario=dataclasses.replace(config.scenario, duration_s=duration_s))


def _l2_lines(runs) -> str:
    return '\n'.join(f'{label}: L2 {m.l2_error_deg:.6g} deg, max |u| {m.max_abs_command_V:.6g} V' for label, m in runs)


def _paper_table_variant_job(job):
    from ..model.config import literal_paper_choices, load_rig_config
    from ..sim.runner import run

    case, controller, period_s, literal, duration_s = job
    config = _short(load_rig_config(f'case{case}', controller, period_s), duration_s)
    return run(literal_paper_choices(config) if literal else config).metrics


def paper_table_variants() -> str:
    """Case 2 with the paper's choices taken literally (1 ms, 5 s; 0.1 ms, 1 s) and ours at 0.1 ms."""
    from ..sim.runner import map_runs

    jobs = [(2, controller, period, literal, duration) for period, literal, duration in
            ((None, True, 5.0), (1e-4, True, 1.0), (1e-4, False, 1.0)) for controller in ('pidc', 'tsmc', 'abtsmc')]
    results = map_runs(_paper_table_variant_job, jobs, start_method='spawn')
    return _l2_lines((f'case {c} {k} period {p} literal {lit} {d:g} s', m) for (c, k, p, lit, d), m in zip(jobs, results))


def _trapped_volume_job(job):
    from ..model.config import load_rig_config
    from ..sim.runner import run

    volume, controller, duration_s = job
    config = _short(load_rig_config('case1', controller), duration_s)
    plant = dataclasses.replace(config.plant, chamber_1_initial_volume_m3=volume, chamber_2_initial_volume_m3=volume)
    model = dataclasses.replace(config.controller.model, chamber_1_initial_volume_m3=volume,
                                chamber_2_initial_volume_m3=volume)
    return run(dataclasses.replace(config, plant=plant,
                                   controller=dataclasses.replace(config.controller, model=model))).metrics


def trapped_volumes() -> str:
    """Case 1, 3 s, the larger trapped volumes with the backstepping controllers."""
    from ..sim.runner import map_runs

    jobs = [(volume, controller, 3.0) for volume in (1.8e-4, 2.4e-4) for controller in ('tsmc', 'abtsmc')]
    results = map_runs(_trapped_volume_job, jobs, start_method='spawn')
    return _l2_lines((f'V0 {v:g} m3 {k} {d:g} s', m) for (v, k, d), m in zip(jobs, results))


def faults() -> str:
    """`ehra faults` on four classes, 6 s (two past the onset)."""
    from ..sim.fault_study import BASELINE, markdown, run_fault_study

    return markdown(run_fault_study(classes=(BASELINE, 'position_bias', 'pressure_bias', 'velocity_scale'),
                                    duration_s=6.0))


def robustness() -> str:
    """`ehra robustness` at three corners, case 1 and fault-free, 3 s."""
    from ..sim import robustness as study

    rows = study.run_study(cases=('case1', study.FAULT_FREE), corners=('nominal', 'all +20%', 'k_t -20%'),
                           conditions=study.StudyConditions(duration_s=3.0))
    return study.format_markdown(rows)


def sensitivity() -> str:
    """`ehra sensitivity` on J and k_t at three factors, 2 s."""
    from ..sim import sensitivity as study

    return study.format_markdown(study.run_study(parameters=('J', 'k_t'), factors=(0.95, 1.0, 1.05), duration_s=2.0))


def sweep_summary() -> str:
    """`ehra sweep --scenarios 12 --seed 1 --duration 2` as printed, without its timing line."""
    from ..sim.sweep.study import run_sweep, summary_table

    lines = summary_table(run_sweep(12, 1, duration_s=2.0, progress=False)).rstrip('\n').split('\n')
    return '\n'.join(lines[:-1])


def isolation() -> str:
    """isolating_ftc on four sensor-fault classes of the isolation study, 6 s."""
    from ..sim import isolation_study as study
    from ..sim.runner import map_runs

    jobs = [('class', 'case1', study.CONTROLLER, 'nominal', fault_class, 6.0, True, False)
            for fault_class in ('sensor_fault', 'position_stuck', 'velocity_bias', 'velocity_stuck')]
    rows = map_runs(study.run_one, jobs)
    return '\n'.join(json.dumps(_rounded({key: row[key] for key in ('fault_class', 'l2_error_deg',
                                                                      'max_abs_command_V', 'isolation')}),
                                 sort_keys=True, default=str) for row in rows)


def _rounded(value):
    """``value`` with every float at 6 significant digits (the digests' resolution)."""
    if isinstance(value, float):
        return float(f'{value:.6g}')
    if isinstance(value, dict):
        return {key: _rounded(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_rounded(item) for item in value]
    return value


DIGESTS = {'paper-table-variants': paper_table_variants, 'trapped-volumes': trapped_volumes, 'faults': faults,
           'robustness': robustness, 'sensitivity': sensitivity, 'sweep-summary': sweep_summary,
           'isolation': isolation}


def digest_path(name: str) -> Path:
    return DIGEST_DIR / f'{name}.txt'


def pinned(name: str) -> str:
    path = digest_path(name)
    return path.read_text() if path.is_file() else ''


def write(name: str, text: str) -> Path:
    path = digest_path(name)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text.rstrip('\n') + '\n')
    return path
