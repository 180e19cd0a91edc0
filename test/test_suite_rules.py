"""The suite's own rules (test/conftest.py): a per-test time limit after which the test fails and
nothing it started is left running; a process a passed test left running fails it; a test not
marked `graph` that starts a node process fails.  Checked on a scratch suite in a pytest
process of its own, with this suite's conftest and setup.cfg."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import PROCESS_TOKEN_ENV, is_node_command, processes_with_token

ROOT = Path(__file__).resolve().parents[1]

SCRATCH_TESTS = '''
import subprocess, sys, time
from pathlib import Path

import pytest

PIDS = Path(__file__).with_name('pids')


def _started(process):
    with PIDS.open('a') as handle:
        handle.write(f'{process.pid}\\n')
    return process


@pytest.mark.timeout(3)
def test_hangs_on_a_child():
    # a shell whose child never ends, read to its end: only the time limit stops it
    child = _started(subprocess.Popen(['bash', '-c', 'sleep 1000; echo done'], stdout=subprocess.PIPE, text=True))
    child.stdout.read()


def test_leaves_a_process_running():
    _started(subprocess.Popen(['sleep', '1000']))


def test_not_graph_starts_a_node_executable():
    subprocess.run([sys.executable, '-m', 'ehra_ros.nodes.plant_node'], timeout=30)


def test_not_graph_starts_a_node_through_a_shell():
    # a process whose command line is a node executable's, started by a child
    _started(subprocess.Popen(['bash', '-c', 'bash -c "exec -a /venv/bin/plant sleep 1"; true'])).wait()


@pytest.mark.graph
def test_graph_may_start_a_node_through_a_shell():
    _started(subprocess.Popen(['bash', '-c', 'bash -c "exec -a /venv/bin/plant sleep 0.5"; true'])).wait()


def test_in_process_passes():
    subprocess.run(['true'], check=True)
'''


@pytest.fixture(scope='module')
def scratch_run(tmp_path_factory):
    """(pytest's output, the pids the scratch tests started) of the scratch suite."""
    directory = tmp_path_factory.mktemp('scratch_suite')
    shutil.copy(ROOT / 'test' / 'conftest.py', directory / 'conftest.py')
    (directory / 'test_scratch.py').write_text(SCRATCH_TESTS)
    env = {k: v for k, v in os.environ.items() if k != PROCESS_TOKEN_ENV}
    env['PYTHONPATH'] = os.pathsep.join([str(ROOT), str(ROOT / 'test')])
    done = subprocess.run([sys.executable, '-m', 'pytest', '-c', str(ROOT / 'setup.cfg'), '--rootdir', str(directory),
                           '-p', 'no:cacheprovider', '-p', 'no:xdist', '-q', '-rA', str(directory)],
                          cwd=directory, env=env, capture_output=True, text=True, timeout=240)
    pids = [int(line) for line in (directory / 'pids').read_text().split()]
    return done.stdout + done.stderr, pids


def _outcome(output: str, name: str) -> str:
    lines = [line for line in output.splitlines() if line.endswith(f'test_scratch.py::{name}')
             or f'test_scratch.py::{name} ' in line]
    return ' | '.join(lines)


def test_a_hanging_test_fails_at_its_time_limit_and_its_processes_are_gone(scratch_run):
    output, pids = scratch_run
    assert 'FAILED' in _outcome(output, 'test_hangs_on_a_child'), output[-3000:]
    assert 'Timeout (>3.0s) from pytest-timeout' in output, output[-3000:]
    alive = [pid for pid in pids if Path(f'/proc/{pid}').exists()
             and Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0] != 'Z']
    assert alive == [], alive


def test_a_process_left_by_a_passed_test_fails_it(scratch_run):
    output, _ = scratch_run
    assert 'ERROR' in _outcome(output, 'test_leaves_a_process_running'), output[-3000:]
    assert 'test_leaves_a_process_running left 1 process(es) running (stopped now)' in output


def test_a_node_in_a_test_not_marked_graph_fails_it(scratch_run):
    output, _ = scratch_run
    assert 'FAILED' in _outcome(output, 'test_not_graph_starts_a_node_executable'), output[-3000:]
    assert 'ERROR' in _outcome(output, 'test_not_graph_starts_a_node_through_a_shell'), output[-3000:]
    assert output.count('starts a node process but is not marked graph') >= 2, output[-3000:]
    assert 'PASSED' in _outcome(output, 'test_graph_may_start_a_node_through_a_shell'), output[-3000:]
    assert 'PASSED' in _outcome(output, 'test_in_process_passes'), output[-3000:]


@pytest.mark.parametrize('command, node', [
    (['/repo/.venv/bin/plant', '--ros-args'], True),
    (['/repo/.venv/bin/python', '/repo/.venv/bin/recorder', '--ros-args'], True),
    (['python3', '-m', 'ehra_ros.nodes.player_node'], True),
    (['ros2', 'run', 'ehra_ros', 'fdi'], True),
    (['python', '/repo/test/rogue_node.py', 'rogue', 'command', '10.0'], True),
    (['python3', '-c', 'import rclpy\nnode = rclpy.create_node("probe")'], True),
    (['bash', '/repo/scripts/run_rig.sh', '--case', '1'], False),       # its nodes are found as they start
    (['/repo/.venv/bin/ehra', 'analyze', 'bag'], False),
    (['python3', '-m', 'ehra_ros.cli', 'sim'], False),
    (['plant'], False),                                                  # a bare word, not an executable's path
    (['python3', '-c', 'from ehra_ros.ros import life_cycle'], False),
])
def test_node_commands_are_recognised(command, node):
    assert is_node_command(command) is node


def test_only_processes_with_the_token_are_found():
    token = 'probe-token'
    env = dict(os.environ, **{PROCESS_TOKEN_ENV: token})
    child = subprocess.Popen(['sleep', '30'], env=env)
    other = subprocess.Popen(['sleep', '30'], env=dict(os.environ, **{PROCESS_TOKEN_ENV: 'another'}))
    try:
        deadline = time.monotonic() + 5
        while child.pid not in processes_with_token(token) and time.monotonic() < deadline:
            time.sleep(0.01)
        found = processes_with_token(token)
        assert child.pid in found and found[child.pid] == ['sleep', '30'] and other.pid not in found
    finally:
        for process in (child, other):
            process.kill()
            process.wait()
