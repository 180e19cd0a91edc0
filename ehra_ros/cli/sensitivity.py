"""`ehra sensitivity`: every controller against one controller-model parameter at a time (in-process)."""
from __future__ import annotations

import json
import sys


def add_parser(sub) -> None:
    from ..sim import sensitivity

    parser = sub.add_parser('sensitivity', help='L2 and end stops against each controller-model parameter '
                            '(J, B, beta_e, k_t, C0) scaled alone (in-process)')
    parser.add_argument('--cases', nargs='+', default=list(sensitivity.CASES), choices=sensitivity.CASES)
    parser.add_argument('--conditions', nargs='+', default=list(sensitivity.CONDITIONS),
                        choices=list(sensitivity.CONDITIONS),
                        help='ideal: no noise, no delay; realistic: sensor noise and a one-period delay')
    parser.add_argument('--controllers', nargs='+', default=list(sensitivity.CONTROLLERS),
                        choices=sensitivity.CONTROLLERS,
                        help='abtsmc_adaptive_gain: the ABTSMC with its input-gain estimate (ours)')
    parser.add_argument('--parameters', nargs='+', default=list(sensitivity.PARAMETERS),
                        choices=sensitivity.PARAMETERS)
    parser.add_argument('--factors', nargs='+', type=float, default=list(sensitivity.FACTORS),
                        help='controller-model value / plant value')
    parser.add_argument('--duration', type=float, default=None, help='simulated seconds (default: the case\'s 20)')
    parser.add_argument('--workers', type=int, default=None, help='processes (default: cores)')
    parser.add_argument('--json', action='store_true', help='JSON list of the runs')
    parser.add_argument('--figure', default=None, metavar='PNG', help='write the L2-against-factor figure here')
    parser.add_argument('--update-readme', action='store_true',
                        help='rewrite the sensitivity tables (docs/model_sensitivity.md)')
    parser.set_defaults(func=run)


def run(args) -> int:
    from dataclasses import asdict

    from ..model.parameters import ConfigError
    from ..sim import sensitivity

    bad = [f for f in args.factors if not 0.0 < f < 10.0]
    if bad:
        raise ConfigError(f'--factors {bad} out of range; allowed (0, 10)')
    if args.duration is not None and not args.duration > 0.0:
        raise ConfigError(f'--duration {args.duration} must be > 0')
    rows = sensitivity.run_study(args.cases, args.conditions, args.controllers, args.parameters, args.factors,
                                 args.duration, args.workers)
    table = sensitivity.format_markdown(rows)
    print(json.dumps([asdict(r) for r in rows], indent=1) if args.json else table)
    if args.figure:
        from ..offline.figures import sensitivity_figure

        sensitivity_figure(rows, args.figure)
        print(f'written: {args.figure}', file=sys.stderr)
    if args.update_readme:
        from .readme_sections import replace_between

        replace_between(table, sensitivity.README_START, sensitivity.README_END)
    return 0
