"""Validate a rig run before anything is started or created (ROS-free, imports only the model).

``scripts/run_rig.sh`` calls it first:

    python -m ehra_ros.ros.rig_check --scenario case1 --controller pid --control-period 0.001 \\
        --duration 2 --mode lockstep --config-dir config --bag bags/x [--prefix run_rig.sh]

It loads the same parameter files and scenario the nodes will load, checks every value
(ranges, unknown keys, control period a whole multiple of the plant step and within the
RK4 stability bound, controller type, a plugin controller or FDI imported and built, run duration) and the bag path (must not exist:
recordings are never overwritten), and prints ONE line ``<prefix>: error: <what, naming
the file/parameter>`` with exit status 2 on the first problem, nothing and status 0 if
the run can start (with ``--print-duration``: the run's duration [s]).  It writes nothing.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

from ..model.config import load_rig_config
from ..model.rig import CONTROL_PERIOD_RANGE_S, DURATION_MAX_S, RUN_MODES
from ..model.controllers import make_controller
from ..model.parameters import ConfigError
from ..model.plant import check_step
from ..model.plugins import NUIO, make_fdi

MODES = RUN_MODES


def check_rig(scenario: str, controller: str | None = None, control_period_s: float | None = None,
              duration_s: float | None = None, mode: str = 'lockstep', config_dir: str | Path | None = None,
              bag: str | Path | None = None, fdi: str | None = None):
    """Raise ConfigError (one-line message) if the run cannot start; return the RigConfig."""
    if mode not in MODES:
        raise ConfigError(f'mode {mode!r} is not one of {", ".join(MODES)}')
    if bag is not None and Path(bag).exists():
        raise ConfigError(f'bag directory {bag} already exists; choose another --bag '
                          '(recordings are never overwritten)')
    directory = Path(config_dir) if config_dir else None
    if directory is not None and not directory.is_dir():
        raise ConfigError(f'config directory {directory} does not exist')
    config = load_rig_config(scenario, controller, control_period_s, directory, fdi)
    period = config.control_period_s
    low, high = CONTROL_PERIOD_RANGE_S
    if not (math.isfinite(period) and low <= period <= high):
        raise ConfigError(f'control period {period!r} s is out of range; allowed [{low}, {high}] s')
    if duration_s is not None:
        if not (math.isfinite(duration_s) and 0.0 < duration_s <= DURATION_MAX_S):
            raise ConfigError(f'duration {duration_s!r} s is out of range; allowed (0, {DURATION_MAX_S:g}] s')
        config = dataclasses.replace(config, scenario=dataclasses.replace(config.scenario, duration_s=duration_s))
    if round(config.scenario.duration_s / period) < 1:
        raise ConfigError(f'duration {config.scenario.duration_s!r} s is shorter than one control period {period!r} s')
    check_step(config.plant, period)  # as EhraPlant does at start-up
    make_controller(config.controller, period)
    if config.fdi_type != NUIO:   # a plugin: imported and built once (the NUIO's design is the node's)
        make_fdi(config)
    return config


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='python -m ehra_ros.ros.rig_check', description=__doc__.split('\n')[0])
    parser.add_argument('--scenario', required=True, help='scenario name in config/scenarios/ or a YAML path')
    parser.add_argument('--controller', default=None)
    parser.add_argument('--fdi', default=None)
    parser.add_argument('--control-period', type=float, default=None)
    parser.add_argument('--duration', type=float, default=None)
    parser.add_argument('--mode', default='lockstep')
    parser.add_argument('--config-dir', default=None)
    parser.add_argument('--bag', default=None)
    parser.add_argument('--prefix', default='ehra rig check')
    parser.add_argument('--print-duration', action='store_true', help='print the run duration [s] on success')
    parser.add_argument('--print-types', action='store_true',
                        help='print the run\'s controller_type and fdi_type (one line each) on success')
    args = parser.parse_args(argv)
    try:
        config = check_rig(args.scenario, args.controller, args.control_period, args.duration, args.mode, args.config_dir,
                           args.bag, args.fdi)
    except (ConfigError, ValueError, TypeError, OSError) as exc:
        print(f'{args.prefix}: error: {" ".join(str(exc).split())}', file=sys.stderr)
        return 2
    if args.print_duration:
        print(repr(config.scenario.duration_s))
    if args.print_types:
        print(config.controller.controller_type)
        print(config.fdi_type)
    return 0


if __name__ == '__main__':
    sys.exit(main())
