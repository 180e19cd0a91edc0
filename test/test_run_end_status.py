"""How a run ends when it completed but is not sound, in realtime as in lockstep: a command
older than the watchdog bound is stale (dropped, counted, no resumption); watchdog trips, an
end stop, no valve command ever reaching the plant, a controller that dropped every sample:
a non-zero status with one line saying why, the bag kept.  The rules are ROS-free
(ros/watchdog.py, ros/node_reports.py); the graph tests check run_rig.sh says them."""
from __future__ import annotations

import os
import shutil
import signal
import time
from pathlib import Path

import pytest

from ehra_ros.ros import node_reports, watchdog
from ehra_ros.ros.watchdog import RealtimeWatchdog, WATCHDOG_EXIT_CODE

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'


# ------------------------------------------------------------------ the rules, no ROS
def test_a_command_older_than_the_bound_is_stale_and_no_resumption():
    dog = RealtimeWatchdog(0.05)
    assert not dog.is_stale(0.95, 1.0)          # 50 ms old: the bound itself is still fresh
    assert dog.is_stale(0.949, 1.0)
    assert not RealtimeWatchdog(0.0).is_stale(0.0, 100.0)   # watchdog off: nothing is stale
    # Tripped at 0.051 s of silence; stale commands are not received, so it stays silent.
    assert dog.check(0.051)[0] == 'trip'
    for t in (0.06, 0.3, 1.0):
        assert dog.check(t)[0] == 'silent'
    dog.command_received(1.0)                   # a fresh command: only now it resumes
    assert dog.check(1.001)[0] == 'resumed'


def test_a_sound_run_ends_with_zero():
    assert watchdog.run_end_status(1000, 1000, 0, None, 0, None, 45.0) == (0, '')


@pytest.mark.parametrize('commands, trips, contacts, code, named', [
    (0, 1, 0, 9, ['no valve command reached the plant in 500 steps', 'watchdog tripped 1']),
    (400, 2, 0, WATCHDOG_EXIT_CODE, ['watchdog tripped 2 time(s), first at t = 0.25 s', '3 stale command(s)']),
    (500, 0, 1, 8, ['end stop (+-45 deg) 1 time(s), first at t = 0.75 s']),
    (500, 1, 2, WATCHDOG_EXIT_CODE, ['watchdog tripped 1', 'end stop (+-45 deg) 2 time(s)']),
])
def test_an_unsound_run_ends_non_zero_naming_every_reason(commands, trips, contacts, code, named):
    assert (watchdog.NO_COMMAND_EXIT_CODE, watchdog.END_STOP_EXIT_CODE) == (9, 8)
    status, line = watchdog.run_end_status(500, commands, trips, 0.25 if trips else None, contacts,
                                  0.75 if contacts else None, 45.0, stale_commands=3)
    assert status == code and line.startswith(watchdog.UNSOUND_RUN_PREFIX) and '\n' not in line
    assert all(text in line for text in named), line
    assert 'the bag is kept' in line


def test_a_node_that_dropped_every_sample_says_so():
    line = node_reports.every_sample_dropped_line({'/a': 300, '/b': 200}, 0, {'of a foreign publisher': 500,
                                                                             'malformed': 0})
    assert line.startswith('dropped every one of its 500 input sample(s) (of a foreign publisher: 500)'), line
    assert node_reports.every_sample_dropped_line({'/a': 300}, 1, {}) is None   # one step computed
    assert node_reports.every_sample_dropped_line({}, 0, {}) is None            # never got a sample


# ------------------------------------------------------------------ the graph
def _cmdline(pid: int) -> bytes:
    try:
        return Path(f'/proc/{pid}/cmdline').read_bytes()
    except OSError:
        return b''   # gone meanwhile


def _config_with_end_stop(tmp_path: Path, stop_rad: float) -> Path:
    config = tmp_path / 'config'
    shutil.copytree(CONFIG, config)
    text = (config / 'plant.yaml').read_text()
    assert 'end_stop_angle_rad: 0.7853981633974483' in text
    (config / 'plant.yaml').write_text(text.replace('end_stop_angle_rad: 0.7853981633974483',
                                                    f'end_stop_angle_rad: {stop_rad!r}'))
    return config


@pytest.mark.graph
@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_a_run_onto_an_end_stop_ends_non_zero_saying_so_and_keeps_its_bag(tmp_path, mode):
    """Case 1's reference (10 sin t deg) against stops at +-0.1 rad (5.7 deg): the vane reaches
    them at t ~ 0.6 s.  Before: status 0 (a WARN in the bag only)."""
    from ehra_ros.offline.bag_analysis import read_bag
    from ehra_ros.ros.dds_env import pick_free_domain_id

    from graph_runs import GraphRun

    config = _config_with_end_stop(tmp_path, 0.1)
    with GraphRun(tmp_path / 'bag', pick_free_domain_id(), '--case', '1', '--controller', 'pid', '--duration', '1.5',
                  '--mode', mode, '--control-period', '0.002', '--config', str(config)) as run:
        code = run.finish()
        assert code == 1, run.stderr
        lines = [line for line in run.stderr.splitlines() if line.startswith('run_rig.sh:')]
        assert len(lines) == 1 and lines[0].startswith("run_rig.sh: node 'plant' failed (status "), run.stderr
        assert 'the bag is kept' in lines[0]
        recorded = read_bag(run.bag)   # closed and complete: every step is in it
        assert recorded.counts['/ehra/sensors/raw/joint_state'] == 750
        assert 'bag: ' in run.stdout and 'Traceback' not in run.stderr


@pytest.mark.graph
@pytest.mark.timing   # a realtime graph keeping pace around a 1 s freeze
def test_realtime_commands_queued_during_a_freeze_are_stale_and_the_run_ends_non_zero(tmp_path):
    """The controller frozen for 1 s, then resumed.  Before: its queued commands (up to 1.4 s
    old) were applied and counted as a resumption, and the run ended with status 0.  Now they
    are dropped as stale, the watchdog resumes on a fresh command only, and the run ends
    with status 1 saying the watchdog tripped."""
    from ehra_ros.ros.dds_env import pick_free_domain_id

    from graph_runs import GraphRun
    from helpers import processes_on_domain

    domain_id = pick_free_domain_id()
    with GraphRun(tmp_path / 'bag', domain_id, '--case', '1', '--controller', 'pid', '--duration', '4',
                  '--mode', 'realtime', '--control-period', '0.002') as run:
        assert run.wait_log('plant', 'all nodes ready: stepping', 90), run.stderr
        time.sleep(0.8)
        controllers = [pid for pid in processes_on_domain(domain_id) if b'/controller\x00' in _cmdline(pid)]
        assert len(controllers) == 1, controllers
        os.kill(controllers[0], signal.SIGSTOP)
        time.sleep(1.0)
        os.kill(controllers[0], signal.SIGCONT)
        code = run.finish()
        plant_log = run.log('plant')
        assert code == 1, run.stderr + plant_log[-3000:]
        assert 'watchdog tripped' in run.stderr and "node 'plant' failed (status 5)" in run.stderr, run.stderr
        assert 'stale, dropped' in plant_log and 'stale command(s) dropped' in plant_log, plant_log[-3000:]


@pytest.mark.graph
@pytest.mark.timing   # realtime
@pytest.mark.slow     # the rogue must win every sample's race against the graph's own fault_injector,
                      # which a loaded 2-core machine does not guarantee (the rule itself: the unit tests above)
def test_realtime_run_without_any_usable_sample_ends_non_zero_with_the_reason(tmp_path):
    """A foreign node named fault_injector publishes NaN vane readings from the start: the
    controller cannot tell it from the graph's own and drops every sample, so no command ever
    reaches the plant.  Before: the valve sat at 0 V and every node exited 0."""
    from ehra_ros.ros.dds_env import pick_free_domain_id

    from graph_runs import GraphRun, Helper

    domain_id = pick_free_domain_id()
    with Helper(domain_id, str(ROOT / 'test' / 'rogue_node.py'), 'fault_injector', 'nan_reading'):
        with GraphRun(tmp_path / 'bag', domain_id, '--case', '1', '--controller', 'pid', '--duration', '2',
                      '--mode', 'realtime', '--control-period', '0.002') as run:
            code = run.finish()
    controller_log = (tmp_path / 'bag.logs' / 'controller.log').read_text()
    assert code == 1, run.stderr
    assert 'no valve command reached the plant in 1000 steps' in run.stderr, run.stderr
    assert 'dropped every one of its' in controller_log, controller_log[-3000:]
    assert "node 'controller' exited with exit code 10: dropped every one of its" in run.stderr, run.stderr
