"""The example package under the real ROS 2 command line: ``colcon build`` of
examples/my_pid_controller into an ament prefix, then ``ros2 run my_pid_controller controller``
joins a graph started by ``scripts/run_rig.sh --external controller`` (1 s, lockstep).

Skipped like test_ros2cli when ``<repo>/../shared/vendor`` (the vendored ros2cli) does not
exist; its environment helpers (ros2cli and colcon in .venv) are reused from there.
"""
from __future__ import annotations

import os
import subprocess
import time

import pytest

from test_ros2cli import CLI_TIMEOUT_S, REPO, VENDOR, VENV, _clean_env, _run, _tail, _works  # noqa: F401 (skips)

from ehra_ros.ros import contract  # noqa: E402
from ehra_ros.offline.bag_analysis import read_bag, run_metrics  # noqa: E402
from helpers import assert_no_orphans  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.graph]

EXAMPLE = REPO / 'examples' / 'my_pid_controller'
RUN_RIG = REPO / 'scripts' / 'run_rig.sh'
DURATION_S = 1.0


@pytest.fixture(scope='module')
def example_prefix(tmp_path_factory) -> dict:
    """The environment after `source <ws>/install/setup.bash` of a colcon build of the example."""
    env = _clean_env()
    if not _works([str(VENV / 'bin' / 'ros2'), '--help'], env):
        result = _run(['bash', str(VENDOR / 'install_ros2cli.sh'), str(VENV)], env, timeout=600)
        assert result.returncode == 0, 'install_ros2cli.sh failed: ' + _tail(result)
    if not _works([str(VENV / 'bin' / 'colcon'), '--help'], env):
        result = _run([str(VENV / 'bin' / 'python'), '-m', 'pip', 'install', '-q', 'colcon-common-extensions'],
                      env, timeout=600)
        assert result.returncode == 0, 'pip install colcon-common-extensions failed: ' + _tail(result)
    workspace = tmp_path_factory.mktemp('example_ws') / 'ws'
    (workspace / 'src').mkdir(parents=True)
    (workspace / 'src' / 'my_pid_controller').symlink_to(EXAMPLE, target_is_directory=True)
    result = _run([str(VENV / 'bin' / 'colcon'), 'build', '--base-paths', 'src', '--packages-select',
                   'my_pid_controller'], dict(env, COLCON_HOME=str(workspace / '.colcon_home')), timeout=300,
                  cwd=workspace)
    assert result.returncode == 0, 'colcon build failed: ' + _tail(result)
    assert not (EXAMPLE / 'build').exists() and not (EXAMPLE / 'install').exists(), 'colcon wrote into the repo'
    result = _run(['bash', '-c', 'source "$1" >/dev/null && env -0', 'bash', str(workspace / 'install' / 'setup.bash')],
                  env, timeout=60)
    assert result.returncode == 0, _tail(result)
    sourced = dict(item.split('=', 1) for item in result.stdout.split('\0') if '=' in item)
    for name in ('PWD', 'OLDPWD', 'SHLVL', '_'):
        sourced.pop(name, None)
    return sourced


def test_ros2_run_of_the_built_example_joins_the_rig(example_prefix, tmp_path, ros_domain_id):
    env = dict(example_prefix, ROS_DOMAIN_ID=str(ros_domain_id))
    result = _run(['ros2', 'pkg', 'executables', 'my_pid_controller'], env, timeout=CLI_TIMEOUT_S)
    assert result.returncode == 0 and result.stdout.split() == [
        'my_pid_controller', 'controller', 'my_pid_controller', 'residual_fdi'], _tail(result)
    bag = tmp_path / 'bag'
    err = tmp_path / 'run_rig.err'
    # The rig from this checkout's ehra_ros (its venv), the example from the ament prefix.
    rig_env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain_id), PYTHONPATH=str(REPO))
    with err.open('w') as err_file:
        script = subprocess.Popen(['bash', str(RUN_RIG), '--case', '1', '--duration', str(DURATION_S), '--bag',
                                   str(bag), '--external', 'controller'], env=rig_env, stdout=subprocess.DEVNULL,
                                  stderr=err_file)
    node = None
    try:
        deadline = time.monotonic() + 120
        while 'waiting for the external controller' not in err.read_text() and script.poll() is None:
            assert time.monotonic() < deadline, err.read_text()
            time.sleep(0.2)
        node = subprocess.Popen(['ros2', 'run', 'my_pid_controller', 'controller'], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        assert script.wait(timeout=300) == 0, err.read_text()[-3000:]
        node_stderr = node.communicate(timeout=60)[1]
        assert node.returncode == 0, node_stderr[-3000:]
    finally:
        for process in (script, node):
            if process is not None and process.poll() is None:
                process.kill()
                process.wait()
    assert "external controller joined: 'my_pid'" in err.read_text()
    recorded = read_bag(bag)
    metrics = run_metrics(recorded)
    assert recorded.controller_type == 'my_pid' and not recorded.notes, recorded.notes
    assert metrics.samples == recorded.counts[contract.VALVE_COMMAND] == round(DURATION_S / 0.001)
    assert_no_orphans(ros_domain_id)
