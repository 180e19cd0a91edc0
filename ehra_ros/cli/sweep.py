"""`ehra sweep`: Monte Carlo sweep of random scenarios, vectorised in-process (no ROS)."""
from __future__ import annotations

import sys

from ..model.controllers import CONTROLLER_TYPES


def add_parser(sub) -> None:
    sweep = sub.add_parser('sweep', help='Monte Carlo sweep of random scenarios, vectorised in-process (no ROS)')
    sweep.add_argument('--scenarios', type=int, default=100, metavar='N', help='random scenarios (default 100)')
    sweep.add_argument('--seed', type=int, default=0, metavar='S', help='seed; scenario i depends on (S, i) only')
    sweep.add_argument('--workers', type=int, default=None, metavar='W', help='processes (default: cores; 1: in-process)')
    sweep.add_argument('--out', default=None, metavar='DIR',
                       help='write sweep_results.csv, summary, meta and PNG plots into DIR (default: print only)')
    sweep.add_argument('--duration', type=float, default=20.0, metavar='S', help='simulated time per run [s]')
    # every controller type is vectorised (test_sweep checks it): no import of the sweep here
    sweep.add_argument('--controllers', '--controller', nargs='+', default=list(CONTROLLER_TYPES),
                       metavar='NAME', help=f'controllers to run on every scenario (default all: '
                                            f'{" ".join(CONTROLLER_TYPES)}); a plugin: package.module:Class or an '
                                            'installed entry point (docs/your_algorithm.md)')
    sweep.add_argument('--fdi', '--fdis', nargs='+', default=None, metavar='NAME', dest='fdis',
                       help='the FDI(s) every controller runs with, side by side (default: fdi.yaml\'s fdi_type, '
                            'nuio); a plugin: package.module:Class or an installed entry point')
    sweep.add_argument('--config', default=None, metavar='DIR',
                       help='parameter files (rig, plant, fdi, controller .yaml) instead of config/')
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
    sweep.set_defaults(func=run)


def run(args) -> int:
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
    from pathlib import Path

    from ..model.config import load_rig_config
    from ..model.controllers import make_controller
    from ..model.parameters import ConfigError
    from ..model.plugins import NUIO, make_fdi

    try:   # every controller and FDI named, imported and built once, before any shard starts
        if args.config is not None and not Path(args.config).is_dir():
            raise ConfigError(f'config directory {args.config} does not exist')
        base = load_rig_config(directory=Path(args.config) if args.config else None)
        base = dataclasses.replace(base, controller=dataclasses.replace(
            base.controller, computation_delay_steps=args.delay_steps))
        for controller in args.controllers:
            make_controller(dataclasses.replace(base.controller, controller_type=controller), base.control_period_s)
        for fdi in args.fdis or ():
            if fdi != NUIO:
                make_fdi(dataclasses.replace(base, fdi_type=fdi))
    except (ConfigError, OSError) as exc:
        print(f'ehra sweep: error: {" ".join(str(exc).split())}', file=sys.stderr)
        return 2
    options = dict(duration_s=args.duration, controllers=tuple(args.controllers), shard_scenarios=args.shard_scenarios,
                   fdis=tuple(args.fdis) if args.fdis else None,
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
    except ConfigError as exc:   # a plugin that failed inside the sweep (sim.sweep.plugin_lanes)
        print(f'ehra sweep: error: {" ".join(str(exc).split())}', file=sys.stderr)
        return 2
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
