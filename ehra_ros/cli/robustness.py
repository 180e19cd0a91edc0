"""`ehra robustness`: every controller under sensor noise, a computation delay and +-20 % model error (in-process)."""
from __future__ import annotations

import json
import sys

from ..model.controllers import CONTROLLER_TYPES


def add_parser(sub) -> None:
    from ..sim import robustness

    robust = sub.add_parser('robustness', help='every controller under sensor noise, a computation delay and '
                            '+-20%% model error (in-process)')
    robust.add_argument('--cases', nargs='+', default=list(robustness.CASES), choices=robustness.CASES)
    robust.add_argument('--controllers', '--controller', nargs='+', default=list(CONTROLLER_TYPES), metavar='NAME',
                        help=f'{" ".join(CONTROLLER_TYPES)} (default all), or plugins: package.module:Class or an '
                             'installed entry point (docs/your_algorithm.md)')
    robust.add_argument('--fdi', default=None, metavar='NAME',
                        help='nuio or a plugin FDI (default: fdi.yaml\'s fdi_type, nuio)')
    robust.add_argument('--config', default=None, metavar='DIR',
                        help='parameter files (rig, plant, fdi, controller .yaml) instead of config/')
    robust.add_argument('--corners', nargs='+', default=list(robustness.CORNERS), choices=list(robustness.CORNERS))
    robust.add_argument('--fraction', type=float, default=0.2, help='relative model error at a corner (0.2 = 20%%)')
    robust.add_argument('--delay', type=int, default=1, help='computation delay [control periods]')
    robust.add_argument('--seed', type=int, default=1, help='seed of the sensor noise')
    robust.add_argument('--no-noise', action='store_true', help='no sensor noise')
    robust.add_argument('--workers', type=int, default=None, help='processes (default: cores)')
    robust.add_argument('--json', action='store_true', help='JSON list of the runs')
    robust.add_argument('--update-readme', action='store_true', help="rewrite the robustness table (docs/flow_ftc.md)")
    robust.set_defaults(func=run)


def run(args) -> int:
    from dataclasses import asdict

    from ..bench.suite import replace_readme_section
    from ..sim import robustness

    from ..model.parameters import ConfigError
    from ..ros.rig_check import check_rig

    conditions = robustness.StudyConditions(fraction=args.fraction, delay_steps=args.delay,
                                            noise_seed=None if args.no_noise else args.seed, fdi_type=args.fdi,
                                            config_dir=args.config)
    try:   # every controller and the FDI named, imported and built once, before any run
        for controller in args.controllers:
            check_rig('case1', controller, config_dir=args.config, fdi=args.fdi)
    except (ConfigError, ValueError, TypeError, OSError) as exc:
        print(f'ehra robustness: error: {" ".join(str(exc).split())}', file=sys.stderr)
        return 2
    progress = None if args.json else (
        lambda done, total: print(f'\rrobustness: {done}/{total} runs', end='' if done < total else '\n',
                                  file=sys.stderr, flush=True))
    rows = robustness.run_study(args.cases, args.controllers, args.corners, conditions, args.workers, progress)
    table = robustness.format_markdown(rows)
    print(json.dumps([asdict(r) for r in rows], indent=1, default=str) if args.json else table)
    if args.update_readme:
        replace_readme_section(table, robustness.README_START, robustness.README_END)
    return 0
