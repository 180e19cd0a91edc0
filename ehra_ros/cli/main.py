"""`ehra` command line: in-process simulation, observer design report, and (with ROS) tools.

    ehra sim --case 3 --controller abtsmc [--control-period 0.001] [--json]
    ehra sim --scenario NAME|FILE [--controller C] [--control-period S] [--json]
    ehra sim --table [--json]
    ehra nuio [--json]
    ehra contract [--update-readme | --schema]
    ehra analyze BAG... [--json | --compare] [--figures DIR]
    ehra replay-fdi BAG OUT_BAG [--threshold-deg X] [-p NAME:=VALUE ...]
    ehra topic list [-t] [-v] | echo TOPIC [--once] | hz TOPIC [--window N] [--clock wall|sim]
    ehra bag reindex BAG
    ehra bench [--json] [--repeat N] [--graph-repeat N] [--duration S] [--update-readme]
    ehra faults [--json] [--update-readme] [--workers N]
    ehra isolation [--json] [--update-readme] [--figure PNG] [--no-long-runs] [--reports] [--workers N]
    ehra readme [--update] [--slow] [--list] [SECTION ...]
    ehra robustness [--cases ...] [--controllers ...] [--corners ...] [--no-noise] [--delay N] [--update-readme]
    ehra sensitivity [--cases ...] [--conditions ...] [--controllers ...] [--parameters ...] [--figure PNG] [--update-readme]
"""
from __future__ import annotations

import argparse
import sys

from ..model.parameters import ConfigError
from . import (sim, sweep, isolation, contract, nuio, analyze, replay_fdi, topic, bag, faults, readme, robustness,
               sensitivity)

#: The verbs, in the order of `ehra --help`; each module has add_parser(sub) and run(args).
VERBS = (sim, sweep, isolation, contract, nuio, analyze, replay_fdi, topic, bag, faults, readme, robustness, sensitivity)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='ehra', description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)
    for verb in VERBS:
        verb.add_parser(sub)
    from ..bench import suite

    bench = sub.add_parser('bench', help='speed and memory figures (ring, graph, in-process) in one run')
    suite.add_arguments(bench)
    bench.set_defaults(func=suite.main)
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
