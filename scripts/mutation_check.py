#!/usr/bin/env python3
"""Mutation check, run by hand before stopping: perturb a gain, a law, a metric, a threshold, a
numerical setting and a tolerance in turn and show that some test fails for each (docs/development.md).

    .venv/bin/python scripts/mutation_check.py [--list] [NAME ...]

Each mutation is applied to a fresh copy of the tracked files (the work tree is never touched)
and the tests named for it run there (pytest -x, PYTHONPATH = the copy).  A mutation is
"caught" when the tests fail; the script exits 1 if any mutation survives.  About 8 minutes
on two cores (the paper-table test is 15 in-process runs per mutation).
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER_TABLE = 'test/test_readme.py::test_the_paper_table_at_1_ms_is_the_printed_one'


@dataclass(frozen=True)
class Mutation:
    name: str
    what: str
    edits: tuple          # ((path, old, new), ...): every ``old`` must occur exactly once
    tests: tuple          # pytest node ids that must fail


MUTATIONS = (
    Mutation('gain-k1', 'backstepping k1 15 -> 10 1/s (default and controller.yaml)',
             (('ehra_ros/model/controllers.py', "position_error_gain_per_s: float = info(15.0,",
               "position_error_gain_per_s: float = info(10.0,"),
              ('config/controller.yaml', 'position_error_gain_per_s: 15.0       # k1',
               'position_error_gain_per_s: 10.0       # k1')),
             (PAPER_TABLE,)),
    Mutation('law-leakage-lanes', 'the sweep lanes drop the leakage flow (Ct = 0)',
             (('ehra_ros/sim/sweep/vectorised.py', 'ct, dist_a, dist_b = self.leakage_coefficient,',
               'ct, dist_a, dist_b = 0.0 * self.leakage_coefficient,'),),
             ('test/test_sweep.py::test_vectorised_lanes_equal_scalar_runner',)),
    Mutation('metric-l2', 'L2 computed as the mean |e| instead of the root mean square',
             (('ehra_ros/model/metrics.py', 'l2_error_deg=float(np.sqrt(np.mean(error_deg ** 2))),',
               'l2_error_deg=float(np.mean(np.abs(error_deg))),'),),
             (PAPER_TABLE,)),
    Mutation('threshold-chi', 'fault threshold chi 5 -> 4.9 deg (default and fdi.yaml)',
             (('ehra_ros/model/observer.py', 'threshold_deg: float = info(5.0,', 'threshold_deg: float = info(4.9,'),
              ('config/fdi.yaml', 'threshold_deg: 5.0 ', 'threshold_deg: 4.9 ')),
             (PAPER_TABLE,)),
    # Widened, not narrowed: a narrower laminar region raises the stiffness bound above the
    # 0.1 ms RK4 step, which the config check refuses before any number is computed.
    Mutation('numerics-laminar', 'valve laminar transition 0.1 -> 0.2 MPa (default and plant.yaml)',
             (('ehra_ros/model/parameters.py', 'valve_laminar_pressure_Pa: float = info(1.0e5,',
               'valve_laminar_pressure_Pa: float = info(2.0e5,'),
              ('config/plant.yaml', 'valve_laminar_pressure_Pa: 1.0e+5', 'valve_laminar_pressure_Pa: 2.0e+5')),
             # The paper table does not move at its printed digits (operating drops are MPa): the law's pin does.
             (PAPER_TABLE, 'test/test_plant.py::test_valve_flow_is_laminar_below_the_documented_0_1_MPa_drop')),
    # One law for the scalar plant and the lanes (model.hydraulics): the lanes' equality cannot see
    # a change of it, the law's written-out pin must.
    Mutation('law-laminar-root', "the laminar cubic's 5 -> 4.5 (model.hydraulics, scalar and lanes alike)",
             (('ehra_ros/model/hydraulics.py', 'return x * (5.0 - x * x / (transition * transition))',
               'return x * (4.5 - x * x / (transition * transition))'),),
             ('test/test_plant.py::test_valve_flow_is_laminar_below_the_documented_0_1_MPa_drop',)),
    Mutation('tolerance-grid', "the analysis' control-grid tolerance 1 % -> 50 % of a period",
             (('ehra_ros/offline/bag_analysis.py', 'GRID_TOLERANCE = 0.01', 'GRID_TOLERANCE = 0.5'),),
             ('test/test_bad_input.py::test_a_stamp_off_the_control_grid_or_a_second_message_for_a_step_is_skipped',)),
)


def tracked_copy(destination: Path) -> None:
    files = subprocess.run(['git', 'ls-files', '-z'], cwd=ROOT, capture_output=True, check=True).stdout
    for name in filter(None, files.decode().split('\0')):
        source, target = ROOT / name, destination / name
        if source.is_file():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)


def apply(copy: Path, mutation: Mutation) -> None:
    for path, old, new in mutation.edits:
        file = copy / path
        text = file.read_text()
        if text.count(old) != 1:
            raise SystemExit(f'mutation_check: {mutation.name}: {path} holds {old!r} {text.count(old)} times '
                             f'(the code moved: update MUTATIONS)')
        file.write_text(text.replace(old, new))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('names', nargs='*', help='mutations to run (default: all)')
    parser.add_argument('--list', action='store_true')
    args = parser.parse_args(argv)
    chosen = [m for m in MUTATIONS if not args.names or m.name in args.names]
    if args.list or not chosen:
        for m in MUTATIONS:
            print(f'{m.name:20s} {m.what}')
        return 0 if chosen or args.list else 2
    survived = []
    for mutation in chosen:
        with tempfile.TemporaryDirectory(prefix=f'ehra_mutation_{mutation.name}_') as directory:
            copy = Path(directory)
            tracked_copy(copy)
            apply(copy, mutation)
            env = dict(os.environ, PYTHONPATH=str(copy), EHRA_CACHE_DIR=str(copy / '.cache'))
            started = time.monotonic()
            done = subprocess.run([sys.executable, '-m', 'pytest', '-q', '-x', '-rfE', '-p', 'no:cacheprovider',
                                   *mutation.tests], cwd=copy, env=env, capture_output=True, text=True)
            took = time.monotonic() - started
        caught = done.returncode == 1
        if done.returncode not in (0, 1):
            print(f'{mutation.name}: pytest could not run (exit {done.returncode}):\n{done.stdout[-1500:]}')
            survived.append(mutation.name)
            continue
        failed = [line for line in done.stdout.splitlines() if line.startswith(('FAILED', 'ERROR'))]
        print(f'{mutation.name:20s} {"caught" if caught else "SURVIVED":8s} {took:5.0f} s  {mutation.what}'
              + (f'\n{"":30s}{failed[0][:150]}' if failed else ''), flush=True)
        if not caught:
            survived.append(mutation.name)
    if survived:
        print(f'mutation_check: {len(survived)} mutation(s) survived: {", ".join(survived)}', file=sys.stderr)
        return 1
    print(f'mutation_check: all {len(chosen)} mutations caught')
    return 0


if __name__ == '__main__':
    sys.exit(main())
