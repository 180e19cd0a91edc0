"""`ehra bench`: the figures of the performance issue, measured in ONE run on this machine.

1. messaging floor: the bare 4-process rclpy ring (ehra_ros.bench.ring), events and
   default executor;
2. the node graph (scripts/run_rig.sh) in lockstep at 1 kHz on a 20 s case-3 ABTSMC run,
   with and without the recorder: wall time, real-time factor, us per control period and
   its ratio to the ring measured in the same run, messages recorded vs steps;
3. the in-process runner: one 20 s case at 1 ms and at 0.1 ms control, and `ehra sim --table`;
4. peak RSS of every node process (each node prints it at exit).
Ring and graph runs alternate and each figure is the median of the repetitions, so a
ratio compares runs made under the same load.  Times are wall-clock; the machine is
noisy: compare the ratios.
"""
from __future__ import annotations

import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ..ros import node_reports
from ..model.metrics import CONTROLLER_ORDER

ROOT = Path(__file__).resolve().parents[2]
RUN_RIG = ROOT / 'scripts' / 'run_rig.sh'
#: Issue 12's targets (lockstep 1 kHz): RTF, ratios to the bare ring, CPU of all nodes per period.
TARGETS = {'graph_rtf_with_recorder': 1.2, 'ratio_with_recorder': 1.5, 'ratio_without_recorder': 1.3,
           'cpu_us_per_period_with_recorder': 1300.0, 'in_process_case_s': 1.0, 'sim_table_s': 15.0}


def graph_run(record: bool, duration_s: float, case: int = 3, controller: str = 'abtsmc',
              checkout: Path = ROOT, mode: str = 'lockstep') -> dict:
    """One graph run through ``checkout``'s scripts/run_rig.sh; figures parsed from node logs
    (and, recorded, the bag's step counts and the plant's run summary: command latency).

    ``checkout``: another working tree of this repository (an A/B baseline): its run_rig.sh
    runs, and its nodes import its own ehra_ros (PYTHONPATH), with this venv's packages."""
    from ..ros.dds_env import localhost_ros_env

    env = localhost_ros_env()
    if Path(checkout).resolve() != ROOT:
        env['PYTHONPATH'] = str(Path(checkout).resolve())
    with tempfile.TemporaryDirectory(prefix='ehra_bench_') as tmp:
        bag = Path(tmp) / 'bag'
        command = ['bash', str(Path(checkout) / 'scripts' / 'run_rig.sh'), '--case', str(case),
                   '--controller', controller, '--duration', str(duration_s), '--bag', str(bag),
                   '--mode', mode] + ([] if record else ['--no-record'])
        started = time.perf_counter()
        result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=1800,
                                cwd=str(checkout))
        total_wall = time.perf_counter() - started
        logs = {p.stem: p.read_text() for p in Path(f'{bag}.logs').glob('*.log')}
        pace = node_reports.parse_run_complete(logs.get('plant', ''))
        # A realtime run that completed with watchdog trips ends with status 1 saying so
        # (ros.watchdog.run_end_status): its figures still count, and so do its trips.
        completed_unsound = result.returncode == 1 and 'run ended non-zero: ' in logs.get('plant', '')
        if (result.returncode != 0 and not completed_unsound) or pace is None:
            return {'error': f'graph run failed (exit {result.returncode}): {result.stderr[-500:]}'}
        steps, wall = pace.steps, pace.wall_s
        usage = {name: figures for text in logs.values() for name, figures in node_reports.parse_resource_lines(text).items()}
        figures = {'steps': steps, 'stepping_wall_s': wall, 'us_per_period': pace.us_per_step,
                   'real_time_factor': duration_s / wall, 'script_wall_s': total_wall,
                   'peak_rss_MiB': {name: u.peak_rss_MiB for name, u in usage.items()}}
        figures['cpu_us_per_period'] = {name: u.cpu_after_startup_s / steps * 1e6 for name, u in usage.items()
                                        if u.cpu_after_startup_s is not None}
        if record:
            from ..ros import contract
            from ..offline.bag_analysis import read_bag

            recorded = read_bag(bag)
            figures['recorded_min_step_count'] = min(recorded.counts.get(t, 0) for t in contract.STEP_TOPICS)
            figures['command_latency_us'] = recorded.command_latency_us
        figures['watchdog_trips'] = node_reports.parse_watchdog_trips(logs.get('plant', ''))
        return figures


def in_process_seconds(control_period_s: float, case: str = 'case3', controller: str = 'abtsmc') -> float:
    from ..sim.runner import run_case

    started = time.perf_counter()
    run_case(case, controller, control_period_s)
    return time.perf_counter() - started


def sim_table_seconds() -> float:
    started = time.perf_counter()
    subprocess.run([sys.executable, '-m', 'ehra_ros.cli', 'sim', '--table'], check=True, capture_output=True)
    return time.perf_counter() - started


def run_suite(repeat: int = 3, graph_repeat: int = 1, duration_s: float = 20.0, ring_cycles: int = 5000,
              progress=print) -> dict:
    from ..model.config import load_rig_config   # here: the cli imports this module to build its parser
    from .ring import run_ring

    ring_events, ring_cpu, ring_default, with_rec, without_rec = [], [], [], [], []
    for index in range(max(repeat, graph_repeat)):
        progress(f'[bench] round {index + 1}: ring')
        ring_result = run_ring(cycles=ring_cycles, executor='events')
        ring_events.append(ring_result['us_per_cycle_median_of_blocks'])
        ring_cpu.append(ring_result.get('cpu_us_per_cycle', math.nan))
        if index < graph_repeat:
            progress(f'[bench] round {index + 1}: graph without recorder')
            without_rec.append(graph_run(False, duration_s))
            progress(f'[bench] round {index + 1}: graph with recorder')
            with_rec.append(graph_run(True, duration_s))
        if index == 0:
            ring_default.append(run_ring(cycles=ring_cycles // 2, executor='default')
                                ['us_per_cycle_median_of_blocks'])
    # The rig's own rate, in real time: 1 kHz, recorded, case 3 with flow_ftc (issue 12's target run).
    progress('[bench] graph realtime 1 kHz with recorder, case 3 flow_ftc')
    realtime = graph_run(True, duration_s, case=3, controller='flow_ftc', mode='realtime')
    for runs in (with_rec, without_rec, [realtime]):
        errors = [r['error'] for r in runs if 'error' in r]
        if errors:
            raise RuntimeError(errors[0])
    from ..model.nuio_design import NuioDesignParameters, cached_design

    cached_design(NuioDesignParameters())
    progress('[bench] in-process runs')
    case_1ms = statistics.median(in_process_seconds(1e-3) for _ in range(repeat))
    case_01ms = in_process_seconds(1e-4)
    table = sim_table_seconds()
    ring = statistics.median(ring_events)

    def graph_summary(runs):
        return {'us_per_period': statistics.median(r['us_per_period'] for r in runs),
                'real_time_factor': statistics.median(r['real_time_factor'] for r in runs),
                'stepping_wall_s': statistics.median(r['stepping_wall_s'] for r in runs),
                'ratio_to_ring': statistics.median(r['us_per_period'] for r in runs) / ring,
                'peak_rss_MiB': runs[-1]['peak_rss_MiB'],
                # CPU time of all the nodes per period: with C cores the period cannot be shorter
                # than this / C, however the work is spread.
                'cpu_us_per_period': statistics.median(sum(r['cpu_us_per_period'].values()) for r in runs),
                'cpu_us_per_period_by_node': runs[-1]['cpu_us_per_period'],
                **({'recorded_min_step_count': min(r['recorded_min_step_count'] for r in runs),
                    'steps': runs[-1]['steps']} if 'recorded_min_step_count' in runs[0] else {})}

    return {
        'machine': {'cpus': os.cpu_count(), 'processor': platform.processor() or platform.machine(),
                    'python': platform.python_version(), 'platform': platform.platform(),
                    'date': time.strftime('%Y-%m-%d')},
        'ring_us_per_cycle': {'events': ring, 'default': statistics.median(ring_default),
                              'events_all': ring_events},
        'ring_cpu_us_per_cycle': statistics.median([c for c in ring_cpu if math.isfinite(c)] or [math.nan]),
        'graph_duration_s': duration_s,
        'graph_control_period_s': load_rig_config().control_period_s,  # run_rig.sh runs rig.yaml's
        'graph_with_recorder': graph_summary(with_rec),
        'graph_without_recorder': graph_summary(without_rec),
        'graph_realtime_flow_ftc': {key: realtime[key] for key in (
            'steps', 'real_time_factor', 'recorded_min_step_count', 'command_latency_us', 'watchdog_trips')},
        'in_process_case_1ms_s': case_1ms,
        'in_process_case_0p1ms_s': case_01ms,
        'sim_table_s': table,
        'targets': TARGETS,
    }


def markdown(result: dict) -> str:
    m, g, n = result['machine'], result['graph_with_recorder'], result['graph_without_recorder']
    r = result.get('graph_realtime_flow_ftc') or {}
    rt_latency = r.get('command_latency_us') or {'median': math.nan, 'p99': math.nan, 'max': math.nan}
    ring = result['ring_us_per_cycle']
    ring_cpu = result['ring_cpu_us_per_cycle']
    t = result['targets']
    rows = [
        ('bare 4-process ring, EventsExecutor', f'{ring["events"]:.0f} us/cycle', '1.00 (reference)', ''),
        ('bare 4-process ring, default executor', f'{ring["default"]:.0f} us/cycle',
         f'{ring["default"] / ring["events"]:.2f}', ''),
        ('graph lockstep 1 kHz, with recorder', f'{g["us_per_period"]:.0f} us/period, RTF {g["real_time_factor"]:.2f}',
         f'{g["ratio_to_ring"]:.2f}', f'RTF >= {t["graph_rtf_with_recorder"]}, ratio <= {t["ratio_with_recorder"]}'),
        ('graph lockstep 1 kHz, no recorder', f'{n["us_per_period"]:.0f} us/period, RTF {n["real_time_factor"]:.2f}',
         f'{n["ratio_to_ring"]:.2f}', f'ratio <= {t["ratio_without_recorder"]}'),
        ('recorded messages per step topic', f'{g["recorded_min_step_count"]} of {g["steps"]} steps', '',
         'no loss'),
        ('graph realtime 1 kHz, with recorder, case 3 flow_ftc',
         f'command latency median {rt_latency["median"]:.0f} us, p99 {rt_latency["p99"]:.0f} us, max '
         f'{rt_latency["max"]:.0f} us; watchdog trips {r["watchdog_trips"]}; step topics '
         f'{r["recorded_min_step_count"]} of {r["steps"]} in the bag', '', 'no trip, no loss'),
        ('in-process 20 s case, 1 ms control', f'{result["in_process_case_1ms_s"]:.2f} s', '',
         f'<= {t["in_process_case_s"]} s'),
        ('in-process 20 s case, 0.1 ms control', f'{result["in_process_case_0p1ms_s"]:.2f} s', '', ''),
        (f'`ehra sim --table` ({3 * len(CONTROLLER_ORDER)} runs)', f'{result["sim_table_s"]:.1f} s', '', f'<= {t["sim_table_s"]} s'),
        ('CPU time per cycle, all 4 ring processes', f'{result["ring_cpu_us_per_cycle"]:.0f} us', '', ''),
        ('CPU time per period, all graph nodes, no recorder',
         f'{n["cpu_us_per_period"]:.0f} us (floor for the period on {m["cpus"]} cores: '
         f'{n["cpu_us_per_period"] / m["cpus"]:.0f} us)', f'{n["cpu_us_per_period"] / ring_cpu:.2f} (CPU)', ''),
        ('CPU time per period, all graph nodes, with recorder',
         f'{g["cpu_us_per_period"]:.0f} us (floor on {m["cpus"]} cores: {g["cpu_us_per_period"] / m["cpus"]:.0f} us); '
         + ', '.join(f'{k} {v:.0f}' for k, v in sorted(g['cpu_us_per_period_by_node'].items())),
         f'{g["cpu_us_per_period"] / ring_cpu:.2f} (CPU)', f'<= {t["cpu_us_per_period_with_recorder"]:.0f} us (the RTF allows '
         f'{result["graph_control_period_s"] * 1e6 / t["graph_rtf_with_recorder"] * m["cpus"]:.0f} us)'),
        ('peak RSS per node (with recorder)', ', '.join(f'{k} {v:.0f} MiB' for k, v in sorted(g['peak_rss_MiB'].items())),
         '', ''),
    ]
    lines = [f'Measured by `ehra bench` on {m["date"]}: {m["cpus"]} cores ({m["processor"]}), Python {m["python"]}, '
             f'{m["platform"]}; graph runs of {result["graph_duration_s"]:g} s simulated, medians of the repetitions.',
             '', '| figure | measured | ratio to ring | target |', '|---|---|---|---|']
    lines += [f'| {a} | {b} | {c} | {d} |' for a, b, c, d in rows]
    return '\n'.join(lines)


README_START, README_END = '<!-- bench:start -->', '<!-- bench:end -->'


def run_ab(baseline: Path, runs: int = 3, duration_s: float = 5.0, progress=print) -> dict:
    """This tree (B) against ``baseline`` (A, another checkout), graph runs alternating A, B, A,
    B, ... with and without the recorder; medians per side."""
    baseline = Path(baseline)
    if not (baseline / 'scripts' / 'run_rig.sh').exists():
        raise RuntimeError(f'{baseline} is not a checkout of this repository (no scripts/run_rig.sh)')
    sides = {'A': baseline, 'B': ROOT}
    runs_by = {(side, record): [] for side in sides for record in (True, False)}
    for index in range(runs):
        for record in (True, False):
            for side, checkout in sides.items():
                progress(f'[bench ab] round {index + 1}: {side} ({checkout}) {"with" if record else "without"} recorder')
                figures = graph_run(record, duration_s, checkout=checkout)
                if 'error' in figures:
                    raise RuntimeError(f'{side}: {figures["error"]}')
                runs_by[side, record].append(figures)

    def summary(figures: list) -> dict:
        by_node = {name: statistics.median(f['cpu_us_per_period'].get(name, math.nan) for f in figures)
                   for name in figures[0]['cpu_us_per_period']}
        return {'us_per_period': statistics.median(f['us_per_period'] for f in figures),
                'cpu_us_per_period': statistics.median(sum(f['cpu_us_per_period'].values()) for f in figures),
                'cpu_us_per_period_by_node': by_node, 'runs': len(figures)}

    return {'baseline': str(baseline), 'duration_s': duration_s, 'date': time.strftime('%Y-%m-%d'),
            **{f'{side}_{"with" if record else "without"}_recorder': summary(figures)
               for (side, record), figures in runs_by.items()}}


def markdown_ab(result: dict) -> str:
    lines = ['| lockstep 1 kHz, case 3 ABTSMC | A: baseline, us/period | B: this tree, us/period | B/A | '
             'A: CPU us/period | B: CPU us/period | B/A | CPU by node, B (A) |', '|---|---|---|---|---|---|---|---|']
    for kind in ('with', 'without'):
        a, b = result[f'A_{kind}_recorder'], result[f'B_{kind}_recorder']
        nodes = ', '.join(f'{name} {b["cpu_us_per_period_by_node"][name]:.0f} '
                          f'({a["cpu_us_per_period_by_node"].get(name, math.nan):.0f})'
                          for name in sorted(b['cpu_us_per_period_by_node']))
        lines.append(f'| {kind} recorder | {a["us_per_period"]:.0f} | {b["us_per_period"]:.0f} | '
                     f'{b["us_per_period"] / a["us_per_period"]:.2f} | {a["cpu_us_per_period"]:.0f} | '
                     f'{b["cpu_us_per_period"]:.0f} | {b["cpu_us_per_period"] / a["cpu_us_per_period"]:.2f} | {nodes} |')
    return '\n'.join(lines)


def update_readme(result: dict, readme: Path | None = None) -> None:
    replace_readme_section(markdown(result), README_START, README_END, readme)


def replace_readme_section(body: str, start: str, end: str, readme: Path | None = None) -> None:
    """Rewrite the part of ``readme`` (default: the README or docs page holding ``start``)
    between the marker lines ``start`` and ``end`` with ``body``."""
    from ..cli.readme_sections import replace_between

    replace_between(body, start, end, readme)


def add_arguments(parser) -> None:
    parser.add_argument('--json', action='store_true', help='print the figures as JSON')
    parser.add_argument('--repeat', type=int, default=3, help='ring and in-process repetitions')
    parser.add_argument('--graph-repeat', type=int, default=1, help='graph runs of each kind')
    parser.add_argument('--duration', type=float, default=20.0, help='simulated seconds per graph run')
    parser.add_argument('--update-readme', action='store_true', help="rewrite the bench section (docs/performance.md)")
    parser.add_argument('--plugins', action='store_true',
                        help='instead: the cost of a plugin controller in the sweep (bench.plugin_cost; with '
                             '--update-readme: rewrite its block in docs/your_algorithm.md)')
    parser.add_argument('--ab', metavar='CHECKOUT', default=None,
                        help='instead: A/B of the graph against another checkout of this repository '
                             '(e.g. `git worktree add ../base main`), runs alternating; --graph-repeat rounds')


def main(args) -> int:
    progress = (lambda msg: print(msg, file=sys.stderr, flush=True))
    if args.plugins:
        from . import plugin_cost

        result = plugin_cost.measure(repeat=max(1, args.repeat))
        print(json.dumps(result, indent=1) if args.json else plugin_cost.markdown(result))
        if args.update_readme:
            replace_readme_section(plugin_cost.markdown(result), plugin_cost.README_START, plugin_cost.README_END)
        return 0
    if args.ab:
        result = run_ab(Path(args.ab), runs=args.graph_repeat, duration_s=args.duration, progress=progress)
        print(json.dumps(result, indent=1) if args.json else markdown_ab(result))
        return 0
    result = run_suite(repeat=args.repeat, graph_repeat=args.graph_repeat, duration_s=args.duration,
                       progress=progress)
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print(markdown(result))
    if args.update_readme:
        update_readme(result)
    return 0


if __name__ == '__main__':
    import argparse

    cli = argparse.ArgumentParser(prog='ehra bench', description=__doc__.split('\n')[0])
    add_arguments(cli)
    sys.exit(main(cli.parse_args()))
