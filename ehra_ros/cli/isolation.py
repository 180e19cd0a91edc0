"""`ehra isolation`: isolating_ftc against the targets of issue 15 (in-process)."""
from __future__ import annotations

import json
import sys


def add_parser(sub) -> None:
    isolation = sub.add_parser('isolation', help='isolating_ftc against the targets of issue 15 (in-process)')
    isolation.add_argument('--json', action='store_true')
    isolation.add_argument('--workers', type=int, default=None, help='processes (default: cores)')
    isolation.add_argument('--no-long-runs', action='store_true', help='skip the 600 s runs (about 5 of the minutes)')
    isolation.add_argument('--figure', default=None, metavar='PNG',
                           help='write the 600 s angle-error figure of flow_ftc and isolating_ftc here')
    isolation.add_argument('--reports', action='store_true', help='every run\'s isolation report on stderr')
    isolation.add_argument('--update-readme', action='store_true', help="rewrite the isolation section (docs/isolating_ftc.md)")
    isolation.set_defaults(func=run)


def run(args) -> int:
    """isolating_ftc against the targets of issue 15 (in-process runs)."""
    from ..bench.suite import replace_readme_section
    from ..sim import isolation_study

    progress = None if args.json else (
        lambda done, total: print(f'\risolation: {done}/{total} runs', end='' if done < total else '\n',
                                  file=sys.stderr, flush=True))
    rows = isolation_study.run_study(long_runs=not args.no_long_runs, workers=args.workers, progress=progress)
    table = isolation_study.markdown(rows)
    if args.json:
        print(json.dumps([{k: v for k, v in r.items() if not k.startswith('trace_')} for r in rows], indent=1))
    else:
        print(table)
    if args.reports:
        print(isolation_study.text_reports(rows), file=sys.stderr)
    if args.figure and not args.no_long_runs:
        from ..offline.figures import long_run_error_figure

        long_run_error_figure(isolation_study.long_run_traces(rows), args.figure)
        print(f'written: {args.figure}', file=sys.stderr)
    if args.update_readme:
        replace_readme_section(table, isolation_study.README_START, isolation_study.README_END)
    return 0
