"""`ehra analyze`: metrics of recorded bags."""
from __future__ import annotations

import json
import os
import sys
import warnings

from .sim import TABLE_NOTE


def add_parser(sub) -> None:
    analyze = sub.add_parser('analyze', help='metrics of recorded bags')
    analyze.add_argument('bags', nargs='+', metavar='BAG')
    analyze.add_argument('--json', action='store_true',
                         help='JSON list, field names as `ehra sim --json` + bag, controller_name, fdi_name, external')
    analyze.add_argument('--figures', metavar='DIR', default=None,
                         help='write the paper\'s Figs. 3-7 equivalents as PNG files into DIR (bags of one case '
                              'with 2+ controllers: their overlay, Figs. 4-6)')
    analyze.add_argument('--compare', action='store_true',
                         help='one table over bags of different controllers/FDIs, built-in and external (by the '
                              'names they announced), beside the paper\'s numbers')
    analyze.set_defaults(func=run)


def run(args) -> int:
    from ..offline.bag_analysis import BagError, read_bag, run_metrics
    from ..model.metrics import format_fdi_table, format_table, table_order

    runs, failed = [], 0
    for path in args.bags:
        if (os.path.isfile(path) and path.endswith('.log')) or (os.path.isdir(path) and path.rstrip('/').endswith('.logs')):
            # A glob such as bags/paper_table_*/case3_* also matches node logs: skip them.
            print(f'ehra analyze: skipping {path}: node logs, not a bag', file=sys.stderr)
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter('error', RuntimeWarning)   # one error line, never numpy's warning text
                run = read_bag(path)
                metrics = run_metrics(run)
        except BagError as exc:
            print(f'ehra analyze: error: {" ".join(str(exc).split())}', file=sys.stderr)
            failed += 1
            continue
        except Exception as exc:  # noqa: BLE001 - never a traceback: a bag no rule above foresaw
            print(f'ehra analyze: error: bag {path} cannot be analysed: {type(exc).__name__}: '
                  f'{" ".join(str(exc).split())}', file=sys.stderr)
            failed += 1
            continue
        for note in run.notes:
            print(f'ehra analyze: {path}: {note}', file=sys.stderr)
        runs.append((str(path), run, metrics))
    runs.sort(key=lambda entry: table_order(entry[2]))
    rows = [m for _, _, m in runs]
    from ..offline.bag_analysis import sensor_isolation_report
    from ..model.isolation import ISOLATING_CONTROLLERS, format_isolation_report

    isolation = {p: sensor_isolation_report(r) if r.controller_type in ISOLATING_CONTROLLERS else None
                 for p, r, _ in runs}
    if args.json:
        print(json.dumps([dict(m.to_dict(), bag=p, controller_name=r.controller_name, fdi_name=r.fdi_name,
                               external=[role for role in ('controller', 'fdi') if r.is_external(role)],
                               sensor_isolation=isolation[p], command_latency_us=r.command_latency_us,
                               mode=(r.run_summary or {}).get('mode'))
                          for p, r, m in runs], indent=1))
    elif rows and args.compare:
        from ..offline.bag_analysis import compare_table

        print(compare_table([(run, m) for _, run, m in runs]))
    elif rows:
        print(format_table(rows))
        print()
        print(format_fdi_table(rows))
        if len(rows) > 1:
            print()
            print(TABLE_NOTE)
        print()
        for path, run, m in runs:
            print(f'bag: {path}  (case {m.case}, {m.controller})')
            latency = run.command_latency_us
            if latency is not None:
                print(f"  command latency (sample published -> command at the plant, {run.run_summary.get('mode', '?')}): "
                      f"median {latency['median']:.0f} us, p99 {latency['p99']:.0f} us, max {latency['max']:.0f} us "
                      f"over {latency['count']} samples")
            if isolation[path] is not None:
                print('sensor isolation (/ehra/fdi/isolation):')
                print(format_isolation_report(isolation[path]))
    if args.figures and runs:
        try:
            from ..offline.figures import write_figures
        except ImportError as exc:
            print(f'ehra analyze: error: --figures needs matplotlib ({exc})', file=sys.stderr)
            return 1
        try:
            written = write_figures([run for _, run, _ in runs], args.figures)
        except BagError as exc:
            print(f'ehra analyze: error: {exc}', file=sys.stderr)
            return 1
        except OSError as exc:
            print(f'ehra analyze: error: cannot write the figures into {args.figures}: {exc.strerror or exc}',
                  file=sys.stderr)
            return 1
        for figure in written:
            print(f'figure: {figure}', file=sys.stderr if args.json else sys.stdout)
    return 1 if failed else 0
