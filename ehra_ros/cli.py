"""`ehra` command line: in-process simulation, observer design report, and (with ROS) tools.

    ehra sim --case 3 --controller abtsmc [--control-period 0.001] [--json]
    ehra sim --table [--json]
    ehra nuio [--json]
    ehra analyze BAG... [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor

from .core.controllers import CONTROLLER_TYPES
from .core.parameters import ConfigError

CASES = (1, 2, 3)
TABLE_NOTE = """\
L2 = sqrt(mean(e^2)) of the TRUE angle error over the whole run, as the paper defines it.
The NUIO-based controllers follow the faulty sensor until |f_s_hat| reaches the 5 deg
threshold (~0.62 s after the 4 s onset); that window alone contributes ~0.44 deg, so the
paper's 0.24-0.49 deg cannot be reached under this metric.  See README, 'Paper vs ours'."""


def _run_one(job):
    from .core.runner import run_case

    case, controller, period = job
    return run_case(f'case{case}', controller, period).metrics


def simulate(jobs, workers: int | None = None):
    """Metrics of each (case, controller, period) job, in order, over worker processes."""
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    if workers <= 1 or len(jobs) == 1:
        return [_run_one(job) for job in jobs]
    from .core.nuio_design import NuioDesignParameters, cached_design

    cached_design(NuioDesignParameters())  # solve once before the workers read the cache
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(_run_one, jobs))


def cmd_sim(args) -> int:
    from .core.metrics import format_table

    if args.table:
        jobs = [(case, controller, args.control_period) for case in CASES for controller in
                ('pid', 'pidc', 'tsmc', 'abtsmc')]
    else:
        jobs = [(args.case, args.controller, args.control_period)]
    rows = simulate(jobs, args.workers)
    if args.json:
        print(json.dumps([r.to_dict() for r in rows], indent=1))
    else:
        print(format_table(rows))
        if args.table:
            print()
            print(TABLE_NOTE)
    return 0


def cmd_nuio(args) -> int:
    from .core.nuio_design import NuioDesignParameters, design_nuio, PAPER_Q

    design = design_nuio(NuioDesignParameters())
    if args.json:
        print(design.to_json())
        return 0
    import numpy as np

    np.set_printoptions(precision=4, suppress=True)
    report = design.report
    print(f'rank(CF) = {report["rank_CF"]}, rank(F) = {report["rank_F"]} (eq 18 holds)')
    print('N =\n', design.N, '\nM = I - N C =\n', design.M, '\nM F =\n', design.M @ design.F)
    paper = report['paper_lmi']
    print(f'\npaper LMI (22), kappa = {paper["kappa"]}: {paper["status"]} ({paper["solver"]})')
    print(f'  certificate: {paper["certificate"]}; v = {paper["null_vector_of_C"]}')
    lmi = report['output_error_lmi']
    print(f'\noutput-error LMI: {lmi["status"]} ({lmi["solver"]}), min eig margin {lmi["min_eig_decay_margin"]:.3g},'
          f' min eig P {lmi["min_eig_P"]:.3g}, observer poles {lmi["observer_poles_per_s"]} 1/s')
    print('P =\n', design.P, '\nL = C^+ K =\n', design.L)
    comparison = report['paper_comparison']
    print(f'\npaper L =\n', np.array(comparison['paper_L']),
          f'\nmax |L - L_paper| = {comparison["max_abs_L_difference"]:.2e}')
    print('paper Q =\n', PAPER_Q, f'\neigenvalues {comparison["paper_Q_eigenvalues"]}: '
          f'positive definite = {comparison["paper_Q_positive_definite"]}')
    return 0


def cmd_analyze(args) -> int:
    from .bag_analysis import BagError, read_bag, run_metrics
    from .core.metrics import format_table

    rows, failed = [], 0
    for path in args.bags:
        try:
            run = read_bag(path)
            metrics = run_metrics(run)
        except BagError as exc:
            print(f'ehra analyze: error: {exc}', file=sys.stderr)
            failed += 1
            continue
        for note in run.notes:
            print(f'ehra analyze: {path}: {note}', file=sys.stderr)
        rows.append((str(path), metrics))
    if args.json:
        print(json.dumps([dict(m.to_dict(), bag=p) for p, m in rows], indent=1))
    elif rows:
        for path, _ in rows:
            print(f'bag: {path}')
        print(format_table([m for _, m in rows]))
    return 1 if failed else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='ehra', description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)
    sim = sub.add_parser('sim', help='run the paper cases in-process (no ROS)')
    sim.add_argument('--case', type=int, choices=CASES, default=3)
    sim.add_argument('--controller', choices=CONTROLLER_TYPES, default='abtsmc')
    sim.add_argument('--control-period', type=float, default=None, metavar='S',
                     help='control period [s] (default: config/rig.yaml, 0.001)')
    sim.add_argument('--table', action='store_true', help='all 3 cases x 4 controllers beside the paper')
    sim.add_argument('--json', action='store_true', help='JSON list of per-run metrics')
    sim.add_argument('--workers', type=int, default=None, help='processes for --table (default: cores)')
    sim.set_defaults(func=cmd_sim)
    nuio = sub.add_parser('nuio', help='design the NUIO (rank test, LMIs) and compare with the paper')
    nuio.add_argument('--json', action='store_true')
    nuio.set_defaults(func=cmd_nuio)
    analyze = sub.add_parser('analyze', help='metrics of recorded bags')
    analyze.add_argument('bags', nargs='+', metavar='BAG')
    analyze.add_argument('--json', action='store_true')
    analyze.set_defaults(func=cmd_analyze)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f'ehra: error: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
