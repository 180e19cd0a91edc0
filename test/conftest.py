"""Shared pytest fixtures.

Every test that touches DDS gets its own ROS_DOMAIN_ID (so tests, parallel
pytest runs and other work on this machine cannot see each other's topics) and
runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (no traffic leaves loopback).
"""

import itertools
import os

import pytest

#: Domain ids handed out: 1..100 (0, everyone's default, is avoided).
_DOMAIN_ID_COUNT = 100
_domain_counter = itertools.count()


def _next_domain_id() -> int:
    """Unique per test within this process, spread across processes by pid."""
    return 1 + (os.getpid() * 7 + next(_domain_counter)) % _DOMAIN_ID_COUNT


@pytest.fixture
def ros_domain_id(monkeypatch) -> int:
    """A fresh ROS_DOMAIN_ID, also exported (with LOCALHOST discovery and our Fast DDS
    profile, as scripts/ros_env.sh sets them) to subprocesses: `pytest` run directly
    behaves as under scripts/test.sh."""
    from ehra_ros.dds_env import domain_id_in_use, localhost_ros_env

    domain_id = _next_domain_id()
    for _ in range(_DOMAIN_ID_COUNT):  # skip ids some other process is using right now
        if not domain_id_in_use(domain_id):
            break
        domain_id = _next_domain_id()
    environment = localhost_ros_env(domain_id)
    for name in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'FASTRTPS_DEFAULT_PROFILES_FILE'):
        if name in environment:
            monkeypatch.setenv(name, environment[name])
    return domain_id


GRAPH_RUN_DURATION_S = 5.0


@pytest.fixture(scope='session')
def case1_abtsmc_graph_bag(tmp_path_factory):
    """One recorded 5 s case-1 ABTSMC lockstep graph run (scripts/run_rig.sh), shared by the
    analysis and replay tests: covers the 4 s sensor-fault onset and its detection."""
    import subprocess
    from pathlib import Path

    pytest.importorskip('rclpy', reason='rclpy (ROS 2) is not importable in this Python')
    from ehra_ros.dds_env import localhost_ros_env, pick_free_domain_id

    bag = tmp_path_factory.mktemp('shared_graph') / 'case1_abtsmc'
    script = Path(__file__).resolve().parents[1] / 'scripts' / 'run_rig.sh'
    result = subprocess.run(['bash', str(script), '--case', '1', '--controller', 'abtsmc', '--duration',
                             str(GRAPH_RUN_DURATION_S), '--bag', str(bag)], env=localhost_ros_env(pick_free_domain_id()),
                            capture_output=True, text=True, timeout=300)
    # The tests that use it check the bag's content (complete, equal to the runner); a failing
    # script with a finalised bag is reported as a warning, not hidden (test_graph tests the script).
    assert (bag / 'metadata.yaml').exists(), result.stdout[-2000:] + result.stderr[-3000:]
    if result.returncode != 0:
        import warnings

        warnings.warn(f'run_rig.sh exited {result.returncode} although the bag was finalised: '
                      f'{result.stderr[-1500:]}')
    return bag
