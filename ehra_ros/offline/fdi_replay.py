"""`ehra replay-fdi`: re-run the FDI on a recorded run's measured sensors, into a new bag.

Three processes on a fresh, loopback-only ROS domain:

* recorder -- records the new bag, stops by itself at the recorded run's last /clock;
* fdi      -- a fresh node with the recorded fdi's parameters (from the bag's run info,
              so by default it is the same observer) plus the caller's overrides; run
              with recording:=false (its outputs then need only the recorder to match);
* player   -- replays everything but the recorded fdi outputs and the recorded fdi run
              info, consumer-paced: after each measured sample it waits for the new fdi's
              f_s_hat (lockstep), so no sample is lost however slow the machine.

The new bag thus holds the original closed-loop run (truth, valve command, controller
state: the controller reacted to the ORIGINAL fdi) with the new fdi's flag and
estimates, so `ehra analyze` reports the new detection time, false alarms and f_s_hat
RMSE (its L2/IAE columns are the recorded closed loop's).
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from dataclasses import fields
from pathlib import Path

from ..ros import contract, contract_v1
from .bag_analysis import BagError, read_bag

#: Default replay speed: what the recorder keeps up with (it records ~11 messages per step).
DEFAULT_RATE = 0.5
#: Wall time [s] the player waits at the end for every reliable sample to be acknowledged
#: (it is then in the recorder's reader cache, which the recorder drains when it stops): a
#: recorder lagging on a loaded machine still gets every sample.  Ends as soon as all are.
PLAYER_EXIT_ACK_WAIT_S = 20.0
#: Wall time [s] the recorder gets to stop by itself after the player ended.
RECORDER_STOP_WAIT_S = 15.0
FDI_OUTPUTS = tuple(t.name for t in contract.published_by('fdi'))


class FdiReplayError(RuntimeError):
    """The replay could not be run or did not complete."""


def recorded_fdi_parameters(run) -> dict:
    """The recorded fdi node's parameters (name -> value) from its run info."""
    from ..model.nuio_design import NuioDesignParameters
    from ..model.observer import FdiParameters
    from ..model.parameters import PlantParameters

    info = run.run_info.get('fdi')
    if info is None:
        raise FdiReplayError(f'bag {run.path} holds no run info of node fdi')
    parameters = {}
    for key, cls, prefix in (('fdi', FdiParameters, ''), ('nuio_design', NuioDesignParameters, ''),
                             ('model', PlantParameters, 'model.')):
        values = info.get(key, {})
        for f in fields(cls):
            if f.name in values:
                parameters[prefix + f.name] = values[f.name]
    rig = info.get('rig') or {}
    missing = [key for key in ('control_period_s', 'scenario_file', 'duration_s') if key not in rig]
    if missing:
        raise FdiReplayError(f'bag {run.path}: the run info of node fdi lacks rig.{", rig.".join(missing)}')
    parameters.update(use_sim_time=True, recording=False, control_period_s=float(rig['control_period_s']),
                      scenario=str(rig['scenario_file']), duration_s=float(rig['duration_s']))
    return parameters


def last_clock_s(bag: Path) -> float:
    """The recorded run's final /clock [s] (sim time)."""
    from rosbags.rosbag2 import Reader

    from .bag_tools import one_line
    from ..ros.cdr import CdrError, read_stamp_ns

    latest = None
    try:
        with Reader(bag) as reader:
            clock = [c for c in reader.connections if c.topic == contract.CLOCK]
            for _, _, raw in (reader.messages(connections=clock) if clock else ()):   # [] would read all
                try:
                    latest = read_stamp_ns(raw) * 1e-9
                except CdrError:
                    continue  # counted by the analysis and the player; not a sim time
    except Exception as exc:  # noqa: BLE001 - rosbags raises several types for damaged bags
        raise FdiReplayError(f'bag {bag} cannot be read: {one_line(exc)}') from None
    if latest is None:
        raise FdiReplayError(f'bag {bag} has no /clock: the fdi replay needs the recorded sim time')
    return latest


def _node(module: str) -> list[str]:
    return [sys.executable, '-m', f'ehra_ros.nodes.{module}']


def _list_parameter(values) -> str:
    return '[' + ','.join(f"'{v}'" for v in values) + ']'


def replay_fdi(bag: str | Path, out_bag: str | Path, overrides: list[str] = (), rate: float = DEFAULT_RATE,
               log_dir: str | Path | None = None, timeout_s: float | None = None) -> Path:
    """Replay ``bag`` into a fresh fdi (parameters as recorded, then ``overrides``) into ``out_bag``."""
    import yaml

    from ..ros.dds_env import localhost_ros_env, pick_free_domain_id

    bag, out_bag = Path(bag), Path(out_bag)
    if out_bag.exists():
        raise FdiReplayError(f'{out_bag} already exists (bags are never overwritten)')
    try:
        run = read_bag(bag)
    except BagError as exc:
        raise FdiReplayError(str(exc)) from None
    # A contract-1 bag holds the measured sensors as one vector topic (the player converts it).
    measured = (contract.MEASURED_SENSOR_TOPICS if run.contract_version >= 2 else (contract_v1.MEASURED_SENSORS,))
    lacking = [t for t in measured if not run.counts.get(t)]
    if lacking:
        raise FdiReplayError(f'bag {bag} holds no {", ".join(lacking)}: the FDI has nothing to replay')
    for override in overrides:
        if ':=' not in override:
            raise FdiReplayError(f"parameter override {override!r} is not NAME:=VALUE")
    end_clock_s = last_clock_s(bag)
    logs = Path(log_dir) if log_dir else out_bag.with_name(out_bag.name + '.logs')
    logs.mkdir(parents=True, exist_ok=True)
    params_file = logs / 'fdi_params.yaml'
    params_file.write_text(yaml.safe_dump({'fdi': {'ros__parameters': recorded_fdi_parameters(run)}}))
    env = localhost_ros_env(pick_free_domain_id())
    commands = {
        'recorder': _node('recorder_node') + [
            '--ros-args', '-p', 'use_sim_time:=true', '-p', f'bag_path:={out_bag}', '-p', 'run_label:=fdi_replay',
            '-p', f'stop_after_clock_s:={end_clock_s!r}'],
        'fdi': _node('fdi_node') + ['--ros-args', '--params-file', str(params_file)]
        + [arg for override in overrides for arg in ('-p', override)],
        'player': _node('player_node') + [
            '--ros-args', '-p', f'bag_path:={bag}', '-p', f'rate:={float(rate)!r}',
            '-p', f'exclude_topics:={_list_parameter(FDI_OUTPUTS)}',
            '-p', "exclude_run_info_of:=['fdi']", '-p', "wait_for_nodes:=['fdi']",
            '-p', 'min_subscribers:=1',
            '-p', 'min_subscribers_per_topic:=' + _list_parameter(f'{t}:=2' for t in contract.MEASURED_SENSOR_TOPICS),
            '-p', f'lockstep_topics:={_list_parameter(contract.MEASURED_SENSOR_TOPICS)}',
            '-p', f'lockstep_reply_topic:={contract.FAULT_ESTIMATE}',
            '-p', f'upgrade_contract_v1:={"true" if run.contract_version < 2 else "false"}',
            '-p', 'wait_strict:=true', '-p', 'wait_for_subscribers_s:=60.0',
            '-p', f'exit_linger_s:={PLAYER_EXIT_ACK_WAIT_S!r}'],
    }
    (logs / 'commands.txt').write_text(''.join(f'{name}: {" ".join(cmd)}\n' for name, cmd in commands.items()))
    processes = {}
    try:
        for name in ('recorder', 'fdi', 'player'):
            with open(logs / f'{name}.log', 'w') as log:
                processes[name] = subprocess.Popen(commands[name], env=env, stdout=log, stderr=subprocess.STDOUT,
                                                   stdin=subprocess.DEVNULL, start_new_session=True)
        budget = timeout_s if timeout_s is not None else 60.0 + 5.0 * end_clock_s / rate
        code = _wait(processes['player'], time.monotonic() + budget, watched=processes['fdi'])
        if code == 'fdi':
            raise FdiReplayError(f'the fdi exited with {processes["fdi"].returncode} before the replay ended: '
                                 f'{_last_error(logs / "fdi.log")} (see {logs / "fdi.log"})')
        if code != 0:
            raise FdiReplayError(f'player exited with {code}; see {logs / "player.log"}:\n'
                                 + _tail(logs / 'player.log'))
        # The recorder stops by itself just after the final /clock; if it missed it, stop it.
        if _wait(processes['recorder'], time.monotonic() + RECORDER_STOP_WAIT_S) != 0:
            processes['recorder'].send_signal(signal.SIGINT)
            processes['recorder'].wait(timeout=30)
            raise FdiReplayError(f'the recorder did not stop at the final /clock ({end_clock_s} s); '
                                 f'see {logs / "recorder.log"}:\n' + _tail(logs / 'recorder.log'))
    finally:
        for process in processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for process in processes.values():
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
    _check_complete(out_bag, run)
    return out_bag


def _wait(process, deadline: float, watched=None):
    """``process``'s exit status, 'timeout' at ``deadline``, or 'fdi' when ``watched`` (the fdi,
    which the player waits for) exits first: the replay cannot go on without it."""
    while True:
        try:
            return process.wait(timeout=max(min(deadline - time.monotonic(), 0.1), 0.01))
        except subprocess.TimeoutExpired:
            if watched is not None and watched.poll() is not None:
                return 'fdi'
            if time.monotonic() >= deadline:
                return 'timeout'


def _last_error(path: Path) -> str:
    """The last line of a node log that says 'error' (else its last line), on one line."""
    try:
        lines = [line.strip() for line in path.read_text(errors='replace').splitlines() if line.strip()]
    except OSError:
        return '(no log)'
    errors = [line for line in lines if 'error' in line.lower()]
    return ' '.join((errors or lines or ['(empty log)'])[-1].split())


def _tail(path: Path, lines: int = 8) -> str:
    try:
        return '\n'.join(path.read_text(errors='replace').splitlines()[-lines:])
    except OSError:
        return ''


def _check_complete(out_bag: Path, original) -> None:
    """The new bag holds every step message the original has (the replayed ones and the new
    fdi's three outputs per measured sample): nothing was lost on the way."""
    try:
        replayed = read_bag(out_bag)
    except BagError as exc:
        raise FdiReplayError(str(exc)) from None
    measured = min(replayed.counts.get(t, 0) for t in contract.MEASURED_SENSOR_TOPICS)
    expected = {t: measured for t in FDI_OUTPUTS}
    expected.update({t: n for t, n in original.counts.items() if t in contract.STEP_TOPICS and t not in FDI_OUTPUTS
                     and t not in contract.MEASURED_SENSOR_TOPICS})
    short = {t: (replayed.counts.get(t, 0), n) for t, n in expected.items() if replayed.counts.get(t, 0) != n}
    if short:
        raise FdiReplayError(f'{out_bag} is incomplete (topic: (messages, expected)): {json.dumps(short)}')
