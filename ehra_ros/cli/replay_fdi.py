"""`ehra replay-fdi`: re-run a fresh fdi node on the measured sensors of a bag."""
from __future__ import annotations

import argparse
import sys


def add_parser(sub) -> None:
    replay = sub.add_parser('replay-fdi', help='re-run a fresh fdi node on the measured sensors of a bag')
    replay.add_argument('bag', metavar='BAG', help='recorded run')
    replay.add_argument('out', metavar='OUT_BAG', help='new bag: the replayed run with the new fdi outputs')
    replay.add_argument('--threshold-deg', type=float, default=None, help='fdi threshold chi [deg]')
    replay.add_argument('-p', '--parameter', action='append', default=[], metavar='NAME:=VALUE',
                        help='any other fdi parameter override (repeatable)')
    replay.add_argument('--rate', type=float, default=0.5,
                        help='player speed (recorded s per wall s); also paced by the fdi\'s replies (lockstep). '
                             'Too fast and the recorder drops messages: the replay then fails its completeness check')
    replay.add_argument('--logs', default=None, metavar='DIR', help='node logs (default OUT_BAG.logs)')
    replay.set_defaults(func=run)


def run(args) -> int:
    from ..offline.fdi_replay import FdiReplayError, replay_fdi

    overrides = list(args.parameter)
    if args.threshold_deg is not None:
        overrides.append(f'threshold_deg:={args.threshold_deg}')
    try:
        replay_fdi(args.bag, args.out, overrides, rate=args.rate, log_dir=args.logs)
    except FdiReplayError as exc:
        print(f'ehra replay-fdi: error: {exc}', file=sys.stderr)
        return 1
    except OSError as exc:  # the logs or the new bag's directory cannot be written (disk full)
        print(f'ehra replay-fdi: error: {exc.filename or args.out}: {exc.strerror or exc}', file=sys.stderr)
        return 1
    print(f'bag: {args.out}')
    from .analyze import run as analyze

    return analyze(argparse.Namespace(bags=[args.out], json=False, figures=None, compare=False))
