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
"""
from __future__ import annotations

import argparse
import json
import os
import sys

from ..model.controllers import CONTROLLER_TYPES
from ..model.parameters import ConfigError

CASES = (1, 2, 3)
TABLE_NOTE = """\
L2 = sqrt(mean(e^2)) of the TRUE angle error over the whole run, as the paper defines it.
The paper's NUIO-based controllers follow the faulty sensor until |f_s_hat| reaches the
5 deg threshold (~0.62 s after the 4 s onset); that window alone contributes ~0.44 deg, so
the paper's 0.24-0.49 deg cannot be reached by them under this metric.  flow_ftc (ours,
not in the paper) uses the NUIO angle all the time.  See docs/paper_vs_ours.md."""


def _run_one(job):
    from ..sim.runner import run

    from ..ros.rig_check import check_rig

    scenario, controller, period, duration_s = job
    config = check_rig(scenario, controller, period, duration_s)
    return run(config).metrics


def simulate(jobs, workers: int | None = None):
    """Metrics of each (scenario name or file, controller, period) job, in order, over worker processes."""
    from ..sim.runner import map_runs

    return map_runs(_run_one, jobs, workers)


def cmd_sim(args) -> int:
    from ..model.metrics import format_fdi_table, format_table

    if args.table:
        from ..model.metrics import CONTROLLER_ORDER

        jobs = [(f'case{case}', controller, args.control_period, args.duration) for case in CASES
                for controller in CONTROLLER_ORDER]
    else:
        scenario = args.scenario or f'case{args.case}'
        jobs = [(scenario, args.controller, args.control_period, args.duration)]
    from ..ros.rig_check import check_rig

    try:  # the checks run_rig.sh makes, one error line
        for scenario, controller, period, duration in jobs[:1]:
            check_rig(scenario, controller, period, duration)
    except (ConfigError, ValueError, TypeError, OSError) as exc:
        print(f'ehra sim: error: {" ".join(str(exc).split())}', file=sys.stderr)
        return 2
    rows = simulate(jobs, args.workers)
    if args.json:
        print(json.dumps([r.to_dict() for r in rows], indent=1))
    else:
        print(format_table(rows))
        print()
        print(format_fdi_table(rows))
        if args.table:
            print()
            print(TABLE_NOTE)
    return 0


def cmd_contract(args) -> int:
    from ..ros import contract

    if args.schema:
        print(json.dumps(contract.ANNOUNCEMENT_SCHEMA, indent=2))
        return 0
    if args.sros2_policy:
        from ..ros.security_policy import policy_xml

        print(policy_xml(), end='')
        return 0
    table = contract.markdown_table()
    print(table)
    if args.update_readme:
        from ..bench.suite import replace_readme_section

        replace_readme_section(table, contract.README_START, contract.README_END)
        replace_readme_section(contract.schema_markdown(), contract.SCHEMA_START, contract.SCHEMA_END)
    return 0


def cmd_nuio(args) -> int:
    from ..model.nuio_design import NuioDesignParameters, design_nuio, PAPER_Q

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
    print('\npaper L =\n', np.array(comparison['paper_L']),
          f'\nmax |L - L_paper| = {comparison["max_abs_L_difference"]:.2e}')
    print('paper Q =\n', PAPER_Q, f'\neigenvalues {comparison["paper_Q_eigenvalues"]}: '
          f'positive definite = {comparison["paper_Q_positive_definite"]}')
    return 0


def cmd_analyze(args) -> int:
    from ..offline.bag_analysis import BagError, read_bag, run_metrics
    from ..model.metrics import format_fdi_table, format_table, table_order

    runs, failed = [], 0
    for path in args.bags:
        if (os.path.isfile(path) and path.endswith('.log')) or (os.path.isdir(path) and path.rstrip('/').endswith('.logs')):
            # A glob such as bags/paper_table_*/case3_* also matches node logs: skip them.
            print(f'ehra analyze: skipping {path}: node logs, not a bag', file=sys.stderr)
            continue
        try:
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


def cmd_topic(args) -> int:
    from ..ros.messages import MessageTypeError
    from .topic_tools import TopicToolError, topic_echo, topic_hz, topic_list

    try:
        if args.topic_command == 'list':
            topic_list(args.discovery_wait, args.show_types, args.verbose)
        elif args.topic_command == 'echo':
            topic_echo(args.topic, once=args.once, count=args.count, timeout_s=args.timeout,
                       duration_s=args.duration)
        else:
            topic_hz(args.topic, window=args.window, clock=args.clock, duration_s=args.duration,
                     timeout_s=args.timeout)
    except (TopicToolError, MessageTypeError) as exc:
        print(f'ehra topic: error: {exc}', file=sys.stderr)
        return 1
    return 0


def cmd_replay_fdi(args) -> int:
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
    return cmd_analyze(argparse.Namespace(bags=[args.out], json=False, figures=None, compare=False))


def cmd_bag_reindex(args) -> int:
    from ..offline.bag_tools import reindex_command

    return reindex_command(args.bag)


def cmd_faults(args) -> int:
    from ..bench.suite import replace_readme_section
    from ..sim.fault_study import README_END, README_START, all_finite, markdown, run_fault_study

    result = run_fault_study(workers=args.workers)
    print(json.dumps(result, indent=1) if args.json else markdown(result))
    if args.update_readme:
        replace_readme_section(markdown(result), README_START, README_END)
    return 0 if all_finite(result) else 1


def cmd_robustness(args) -> int:
    from dataclasses import asdict

    from ..bench.suite import replace_readme_section
    from ..sim import robustness

    conditions = robustness.StudyConditions(fraction=args.fraction, delay_steps=args.delay,
                                            noise_seed=None if args.no_noise else args.seed)
    progress = None if args.json else (
        lambda done, total: print(f'\rrobustness: {done}/{total} runs', end='' if done < total else '\n',
                                  file=sys.stderr, flush=True))
    rows = robustness.run_study(args.cases, args.controllers, args.corners, conditions, args.workers, progress)
    table = robustness.format_markdown(rows)
    print(json.dumps([asdict(r) for r in rows], indent=1, default=str) if args.json else table)
    if args.update_readme:
        replace_readme_section(table, robustness.README_START, robustness.README_END)
    return 0


def cmd_isolation(args) -> int:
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


def cmd_readme(args) -> int:
    """Check (default) or rewrite the README's generated sections."""
    from . import readme_sections

    sections = readme_sections.SECTIONS
    if args.list:
        for section in sections.values():
            print(f'{section.name:22s} {section.cost:6s} {section.command}')
        return 0
    unknown = [name for name in args.names if name not in sections]
    if unknown:
        print(f'ehra readme: error: unknown section(s) {unknown}; known: {list(sections)}', file=sys.stderr)
        return 2
    names = args.names or [s.name for s in sections.values() if s.cost == 'cheap' or args.slow]
    stale = []
    for name in names:
        print(f'ehra readme: {name} ...', file=sys.stderr, flush=True)
        fresh = sections[name].render()
        if args.update:
            document = readme_sections.replace_section(name, fresh)
            print(f'rewritten: {document.relative_to(readme_sections.ROOT)} section {name}')
            continue
        diff = readme_sections.difference(name, fresh)
        if diff:
            stale.append(name)
            print(diff)
    if stale:
        print(f'ehra readme: README.md or docs/ differ from fresh output in {", ".join(stale)}: if the change is '
              f'meant, run `ehra readme --update {" ".join(stale)}` and commit the pages with it', file=sys.stderr)
        return 1
    if not args.update:
        print(f'README.md and docs/ sections up to date: {", ".join(names)}')
    return 0


def cmd_sweep(args) -> int:
    """Monte Carlo sweep: random scenarios x controllers, vectorised, sharded over processes or a Dask cluster."""
    from ..sim.sweep.scenarios import SweepRanges
    from ..sim.sweep.study import run_sweep, summary_table, write_results

    if args.scenarios < 1 or args.duration <= 0.0 or (args.workers is not None and args.workers < 1):
        print('ehra sweep: error: --scenarios and --workers must be >= 1 and --duration > 0', file=sys.stderr)
        return 2
    if not 0.0 <= args.model_mismatch < 1.0:
        print('ehra sweep: error: --model-mismatch must be in [0, 1)', file=sys.stderr)
        return 2
    defaults = SweepRanges()
    for name in ('fault_free_probability', 'sensor_noise_probability'):
        if getattr(args, name) is None:
            setattr(args, name, getattr(defaults, name))
    if not (0.0 <= args.fault_free_probability <= 1.0 and 0.0 <= args.sensor_noise_probability <= 1.0):
        print('ehra sweep: error: --fault-free-probability and --sensor-noise-probability must be in [0, 1]',
              file=sys.stderr)
        return 2
    if not 0 <= args.delay_steps <= 100:
        print('ehra sweep: error: --delay-steps must be in [0, 100]', file=sys.stderr)
        return 2
    if args.dask_scheduler and args.workers is not None:
        print('ehra sweep: error: --workers sizes the local pool; on a Dask cluster its worker threads count '
              '(--shard-scenarios sizes the shards)', file=sys.stderr)
        return 2
    if args.dask_timeout is not None and args.dask_timeout <= 0.0:
        print('ehra sweep: error: --dask-timeout must be > 0', file=sys.stderr)
        return 2
    import dataclasses

    from ..model.config import load_rig_config

    base = load_rig_config()
    base = dataclasses.replace(base, controller=dataclasses.replace(
        base.controller, computation_delay_steps=args.delay_steps))
    options = dict(duration_s=args.duration, controllers=tuple(args.controllers), shard_scenarios=args.shard_scenarios,
                   ranges=SweepRanges(model_mismatch_fraction=args.model_mismatch,
                                      fault_free_probability=args.fault_free_probability,
                                      sensor_noise_probability=args.sensor_noise_probability),
                   base=base, progress=not args.no_progress)
    try:
        if args.dask_scheduler:
            from ..sim.sweep.cluster import ClusterError, run_sweep_on_cluster

            try:
                timeout = {} if args.dask_timeout is None else {'connect_timeout_s': args.dask_timeout}
                result = run_sweep_on_cluster(args.dask_scheduler, args.scenarios, args.seed, **timeout, **options)
            except ClusterError as error:
                print(f'ehra sweep: error: {error}', file=sys.stderr)
                return 2
        else:
            result = run_sweep(args.scenarios, args.seed, workers=args.workers, **options)
    except KeyboardInterrupt:
        stopped = 'queued shards cancelled on the cluster' if args.dask_scheduler else 'workers stopped'
        print(f'\nehra sweep: interrupted ({stopped})', file=sys.stderr)
        return 130
    print(summary_table(result))
    if args.out:
        for path in write_results(result, args.out):
            print(f'written: {path}')
        if not args.no_plots:
            try:
                from ..offline.figures import sweep_figures

                written = sweep_figures(result, args.out)
            except ImportError as exc:
                print(f'ehra sweep: plots skipped, matplotlib is not importable ({exc})', file=sys.stderr)
            else:
                for path in written:
                    print(f'written: {path}')
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='ehra', description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)
    sim = sub.add_parser('sim', help='run the paper cases in-process (no ROS)')
    sim.add_argument('--case', type=int, choices=CASES, default=3)
    sim.add_argument('--scenario', default=None, metavar='NAME|FILE',
                     help='any scenario: a name in config/scenarios/ or a YAML file (instead of --case)')
    sim.add_argument('--controller', choices=CONTROLLER_TYPES, default='abtsmc')
    sim.add_argument('--control-period', type=float, default=None, metavar='S',
                     help='control period [s] (default: config/rig.yaml, 0.001)')
    sim.add_argument('--duration', type=float, default=None, metavar='S',
                     help='simulated time [s] (default: the scenario\'s; e.g. 600 for a long run)')
    sim.add_argument('--table', action='store_true', help='all 3 cases x 5 controllers (the paper\'s 4 and flow_ftc) beside the paper')
    sim.add_argument('--json', action='store_true', help='JSON list of per-run metrics')
    sim.add_argument('--workers', type=int, default=None, help='processes for --table (default: cores)')
    sim.set_defaults(func=cmd_sim)
    sweep = sub.add_parser('sweep', help='Monte Carlo sweep of random scenarios, vectorised in-process (no ROS)')
    sweep.add_argument('--scenarios', type=int, default=100, metavar='N', help='random scenarios (default 100)')
    sweep.add_argument('--seed', type=int, default=0, metavar='S', help='seed; scenario i depends on (S, i) only')
    sweep.add_argument('--workers', type=int, default=None, metavar='W', help='processes (default: cores; 1: in-process)')
    sweep.add_argument('--out', default=None, metavar='DIR',
                       help='write sweep_results.csv, summary, meta and PNG plots into DIR (default: print only)')
    sweep.add_argument('--duration', type=float, default=20.0, metavar='S', help='simulated time per run [s]')
    # every controller type is vectorised (test_sweep checks it): no import of the sweep here
    sweep.add_argument('--controllers', nargs='+', choices=CONTROLLER_TYPES, default=list(CONTROLLER_TYPES),
                       metavar='NAME', help=f'controllers to run on every scenario (default all: '
                                            f'{" ".join(CONTROLLER_TYPES)})')
    sweep.add_argument('--model-mismatch', type=float, default=0.2, metavar='FRACTION',
                       help='controller-model J, B, beta_e, k_t, C0 scaled by U(1-F, 1+F) (default 0.2)')
    sweep.add_argument('--fault-free-probability', type=float, default=None, metavar='P',
                       help='share of scenarios drawn with no fault of any kind (default: SweepRanges\')')
    sweep.add_argument('--sensor-noise-probability', type=float, default=None, metavar='P',
                       help='share of scenarios with run-wide sensor noise (default: SweepRanges\'; 1: realistic)')
    sweep.add_argument('--delay-steps', type=int, default=0, metavar='N',
                       help='computation delay of every controller [control periods] (default 0; 1: realistic)')
    sweep.add_argument('--shard-scenarios', type=int, default=None, metavar='K',
                       help='scenarios per shard (default: N / workers, at most 500)')
    sweep.add_argument('--no-plots', action='store_true', help='with --out: CSV and summary only')
    sweep.add_argument('--no-progress', action='store_true', help='no progress bar on stderr')
    sweep.add_argument('--dask-scheduler', default=None, metavar='ADDRESS',
                       help='run the shards on the Dask cluster of this scheduler (e.g. tcp://host:8786; needs the '
                            'dask extra, and this ehra_ros on every worker)')
    sweep.add_argument('--dask-timeout', type=float, default=None, metavar='S',
                       help='with --dask-scheduler: seconds to reach the scheduler, and then for a worker to join '
                            '(default: sim.sweep.cluster.DEFAULT_CONNECT_TIMEOUT_S, 10)')
    sweep.set_defaults(func=cmd_sweep)
    isolation = sub.add_parser('isolation', help='isolating_ftc against the targets of issue 15 (in-process)')
    isolation.add_argument('--json', action='store_true')
    isolation.add_argument('--workers', type=int, default=None, help='processes (default: cores)')
    isolation.add_argument('--no-long-runs', action='store_true', help='skip the 600 s runs (about 5 of the minutes)')
    isolation.add_argument('--figure', default=None, metavar='PNG',
                           help='write the 600 s angle-error figure of flow_ftc and isolating_ftc here')
    isolation.add_argument('--reports', action='store_true', help='every run\'s isolation report on stderr')
    isolation.add_argument('--update-readme', action='store_true', help="rewrite the isolation section (docs/isolating_ftc.md)")
    isolation.set_defaults(func=cmd_isolation)
    contract_parser = sub.add_parser('contract', help="the graph's topics: type, producer, consumers, stamp, fields")
    contract_parser.add_argument('--update-readme', action='store_true', help="rewrite the README's topic table")
    contract_parser.add_argument('--schema', action='store_true',
                                 help='print the JSON Schema of the announcement on /ehra/run_info (join protocol)')
    contract_parser.add_argument('--sros2-policy', action='store_true',
                                 help='print the SROS2 access-control policy (one enclave per node, the topics the '
                                      'table gives it); an apt ROS 2 install can enforce it, the PyPI build cannot')
    contract_parser.set_defaults(func=cmd_contract)
    nuio = sub.add_parser('nuio', help='design the NUIO (rank test, LMIs) and compare with the paper')
    nuio.add_argument('--json', action='store_true')
    nuio.set_defaults(func=cmd_nuio)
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
    analyze.set_defaults(func=cmd_analyze)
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
    replay.set_defaults(func=cmd_replay_fdi)
    topic = sub.add_parser('topic', help='live topics without ros2cli: list, echo, hz')
    topic_sub = topic.add_subparsers(dest='topic_command', required=True)
    listing = topic_sub.add_parser('list', help='topics in the graph')
    listing.add_argument('-t', '--show-types', action='store_true')
    listing.add_argument('-v', '--verbose', action='store_true', help='types and publisher/subscriber counts')
    listing.add_argument('--discovery-wait', type=float, default=1.0, metavar='S',
                         help='wall time [s] to discover the graph before listing')
    echo = topic_sub.add_parser('echo', help='print the messages of a topic')
    echo.add_argument('topic')
    echo.add_argument('--once', action='store_true', help='print one message and exit')
    echo.add_argument('--count', type=int, default=0, metavar='N', help='print N messages and exit')
    echo.add_argument('--timeout', type=float, default=10.0, metavar='S',
                      help='wall time [s] to wait for a publisher (and, with --once/--count, the messages)')
    echo.add_argument('--duration', type=float, default=0.0, metavar='S', help='stop after S s (0 = Ctrl-C)')
    hz = topic_sub.add_parser('hz', help='average publishing rate of a topic')
    hz.add_argument('topic')
    hz.add_argument('--window', type=int, default=1000, metavar='N', help='messages averaged over')
    hz.add_argument('--clock', choices=('wall', 'sim'), default='wall',
                    help='time base: wall (receipt, steady clock) or sim (latest /clock at receipt)')
    hz.add_argument('--duration', type=float, default=0.0, metavar='S', help='stop after S s (0 = Ctrl-C)')
    hz.add_argument('--timeout', type=float, default=10.0, metavar='S', help='wall time [s] to wait for a publisher')
    topic.set_defaults(func=cmd_topic)
    bag = sub.add_parser('bag', help='bag maintenance')
    bag_sub = bag.add_subparsers(dest='bag_command', required=True)
    reindex = bag_sub.add_parser('reindex', help='rebuild a bag whose recorder was killed (keeps the original)')
    reindex.add_argument('bag', metavar='BAG')
    reindex.set_defaults(func=cmd_bag_reindex)
    faults = sub.add_parser('faults', help='response of the NUIO and every controller to each sensor-fault class')
    faults.add_argument('--json', action='store_true', help='JSON: the specs used and one entry per run')
    faults.add_argument('--update-readme', action='store_true', help="rewrite the fault-classes table (docs/fault_classes.md)")
    faults.add_argument('--workers', type=int, default=None, help='processes (default: cores)')
    faults.set_defaults(func=cmd_faults)
    from ..sim import robustness

    readme = sub.add_parser('readme', help="check or rewrite the generated sections of README.md and docs/ (numbers from commands)")
    readme.add_argument('names', nargs='*', metavar='SECTION', help='sections (default: the cheap ones; see --list)')
    readme.add_argument('--update', action='store_true', help='rewrite the sections from fresh runs (default: check)')
    readme.add_argument('--slow', action='store_true', help='with no SECTION: the slow sections too (minutes)')
    readme.add_argument('--list', action='store_true', help='list the sections, their cost and their command')
    readme.set_defaults(func=cmd_readme)
    robust = sub.add_parser('robustness', help='every controller under sensor noise, a computation delay and '
                            '+-20%% model error (in-process)')
    robust.add_argument('--cases', nargs='+', default=list(robustness.CASES), choices=robustness.CASES)
    robust.add_argument('--controllers', nargs='+', default=list(CONTROLLER_TYPES), choices=CONTROLLER_TYPES)
    robust.add_argument('--corners', nargs='+', default=list(robustness.CORNERS), choices=list(robustness.CORNERS))
    robust.add_argument('--fraction', type=float, default=0.2, help='relative model error at a corner (0.2 = 20%%)')
    robust.add_argument('--delay', type=int, default=1, help='computation delay [control periods]')
    robust.add_argument('--seed', type=int, default=1, help='seed of the sensor noise')
    robust.add_argument('--no-noise', action='store_true', help='no sensor noise')
    robust.add_argument('--workers', type=int, default=None, help='processes (default: cores)')
    robust.add_argument('--json', action='store_true', help='JSON list of the runs')
    robust.add_argument('--update-readme', action='store_true', help="rewrite the robustness table (docs/flow_ftc.md)")
    robust.set_defaults(func=cmd_robustness)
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
