"""`ehra faults`: response of the NUIO and every controller to each sensor-fault class."""
from __future__ import annotations

import json


def add_parser(sub) -> None:
    faults = sub.add_parser('faults', help='response of the NUIO and every controller to each sensor-fault class')
    faults.add_argument('--json', action='store_true', help='JSON: the specs used and one entry per run')
    faults.add_argument('--update-readme', action='store_true', help="rewrite the fault-classes table (docs/fault_classes.md)")
    faults.add_argument('--workers', type=int, default=None, help='processes (default: cores)')

    faults.set_defaults(func=run)


def run(args) -> int:
    from ..bench.suite import replace_readme_section
    from ..sim.fault_study import README_END, README_START, all_finite, markdown, run_fault_study

    result = run_fault_study(workers=args.workers)
    print(json.dumps(result, indent=1) if args.json else markdown(result))
    if args.update_readme:
        replace_readme_section(markdown(result), README_START, README_END)
    return 0 if all_finite(result) else 1
