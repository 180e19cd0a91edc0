"""`ehra sim`: run the paper cases in-process (no ROS)."""
from __future__ import annotations

import json
import sys

from ..model.controllers import CONTROLLER_TYPES
from ..model.parameters import ConfigError

CASES = (1, 2, 3)
TABLE_NOTE = """\
L2 = sqrt(mean(e^2)) of the TRUE angle error over the whole run, as the paper defines it.
The paper's NUIO-based controllers follow the faulty sensor until |f_s_hat| reaches the
5 deg threshold (~0.62 s after the 4 s onset); that window alone contributes ~0.44 deg, so
the paper's 0.24-0.49 deg cannot be reached by them under this metric.  flow_ftc (ours,
not in the paper) uses the NUIO angle all the time.  See docs/paper_vs_ours.md."""


def _run_one(job):
    from ..sim.runner import run

    from ..ros.rig_check import check_rig

    scenario, controller, period, duration_s, fdi, config_dir = job
    config = check_rig(scenario, controller, period, duration_s, config_dir=config_dir, fdi=fdi)
    result = run(config)
    return result.metrics, result.faults


def simulate(jobs, workers: int | None = None):
    """Metrics of each (scenario name or file, controller, period, duration, fdi, config dir) job, in
    order, over worker processes."""
    from ..sim.runner import map_runs

    return [metrics for metrics, _ in map_runs(_run_one, jobs, workers)]


def add_parser(sub) -> None:
    sim = sub.add_parser('sim', help='run the paper cases in-process (no ROS)')
    sim.add_argument('--case', type=int, choices=CASES, default=3)
    sim.add_argument('--scenario', default=None, metavar='NAME|FILE',
                     help='any scenario: a name in config/scenarios/ or a YAML file (instead of --case)')
    sim.add_argument('--controller', default='abtsmc', metavar='NAME',
                     help=f'{", ".join(CONTROLLER_TYPES)}, a plugin package.module:Class or an installed entry point '
                          '(docs/your_algorithm.md); default abtsmc')
    sim.add_argument('--fdi', default=None, metavar='NAME',
                     help='nuio, a plugin package.module:Class or an installed entry point (default: fdi.yaml\'s '
                          'fdi_type, nuio)')
    sim.add_argument('--config', default=None, metavar='DIR',
                     help='parameter files (rig, plant, fdi, controller .yaml) instead of config/, as run_rig.sh')
    sim.add_argument('--control-period', type=float, default=None, metavar='S',
                     help='control period [s] (default: config/rig.yaml, 0.001)')
    sim.add_argument('--duration', type=float, default=None, metavar='S',
                     help='simulated time [s] (default: the scenario\'s; e.g. 600 for a long run)')
    sim.add_argument('--table', action='store_true', help='all 3 cases x 5 controllers (the paper\'s 4 and flow_ftc) beside the paper')
    sim.add_argument('--json', action='store_true', help='JSON list of per-run metrics')
    sim.add_argument('--workers', type=int, default=None, help='processes for --table (default: cores)')
    sim.set_defaults(func=run)


def run(args) -> int:
    from ..model.metrics import format_fdi_table, format_table

    if args.table:
        from ..model.metrics import CONTROLLER_ORDER

        jobs = [(f'case{case}', controller, args.control_period, args.duration, args.fdi, args.config)
                for case in CASES for controller in CONTROLLER_ORDER]
    else:
        scenario = args.scenario or f'case{args.case}'
        jobs = [(scenario, args.controller, args.control_period, args.duration, args.fdi, args.config)]
    from ..ros.rig_check import check_rig
    from ..sim.runner import map_runs

    try:  # the checks run_rig.sh makes, one error line
        for scenario, controller, period, duration, fdi, config_dir in jobs[:1]:
            check_rig(scenario, controller, period, duration, config_dir=config_dir, fdi=fdi)
    except (ConfigError, ValueError, TypeError, OSError) as exc:
        print(f'ehra sim: error: {" ".join(str(exc).split())}', file=sys.stderr)
        return 2
    outcomes = map_runs(_run_one, jobs, args.workers)
    rows = [metrics for metrics, _ in outcomes]
    for (scenario, *_), (metrics, faults) in zip(jobs, outcomes):   # run-time failures: the safe state, said
        if faults:
            print(f'ehra sim: {metrics.controller} in {scenario}: {faults}', file=sys.stderr)
    if args.json:
        print(json.dumps([r.to_dict() for r in rows], indent=1))
    else:
        print(format_table(rows))
        print()
        print(format_fdi_table(rows))
        if args.table:
            print()
            print(TABLE_NOTE)
    return 0
