"""Shared pytest fixtures.

Every test that touches DDS gets its own ROS_DOMAIN_ID (so tests, parallel
pytest runs and other work on this machine cannot see each other's topics) and
runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (no traffic leaves loopback).
"""

import itertools
import os
import subprocess
from pathlib import Path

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
    from ehra_ros.ros.dds_env import domain_id_in_use, localhost_ros_env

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
REPO = Path(__file__).resolve().parents[1]

# --- markers, required dependencies and the skip policy ------------------------------------------
#: Imports every `ros` / `graph` test needs.  They are required dependencies (setup_venv.sh
#: installs them): if one fails, the run stops with that error instead of skipping ~90 tests.
REQUIRED_ROS_IMPORTS = ('rclpy', 'std_msgs.msg', 'sensor_msgs.msg', 'rosgraph_msgs.msg', 'diagnostic_msgs.msg',
                        'rosbags', 'mcap', 'matplotlib')
#: A skip whose reason starts with this is one a user's machine may legitimately take (the
#: vendored ros2cli of our machines is absent).  Any other skip fails the run, and with
#: EHRA_REQUIRE_ALL_TESTS=1 (CI) this one does too.
OPTIONAL_SKIP_PREFIX = 'optional:'
SLOW_ENV = 'EHRA_SLOW_TESTS'


def slow_tests_enabled() -> bool:
    return os.environ.get(SLOW_ENV, '') not in ('', '0')


#: Session fixtures that are whole runs (tens of seconds): under pytest-xdist every module that
#: uses one goes to the same worker, so that it is computed once.
SHARED_RUN_FIXTURES = ('paper_runs', 'case1_abtsmc_graph')


def _group_for_xdist(items) -> None:
    """Mark each test with its xdist_group (for scripts/test.sh's ``--dist loadgroup``): its
    module, so a module's fixtures are computed once, merged with every module that shares one
    of SHARED_RUN_FIXTURES with it."""
    parent: dict[str, str] = {}

    def root(name: str) -> str:
        while parent.setdefault(name, name) != name:
            name = parent[name]
        return name

    modules = [item.nodeid.split('::')[0] for item in items]
    for item, module in zip(items, modules):
        for fixture in SHARED_RUN_FIXTURES:
            if fixture in item.fixturenames:
                parent[root(module)] = root(fixture)
    for item, module in zip(items, modules):
        item.add_marker(pytest.mark.xdist_group(root(module)))


def pytest_collection_modifyitems(config, items):
    """`graph` implies `ros`; `slow` tests are deselected unless EHRA_SLOW_TESTS=1; the ROS
    imports are checked once if any selected test needs them."""
    if config.pluginmanager.hasplugin('xdist'):
        _group_for_xdist(items)
    selected, slow = [], []
    for item in items:
        if item.get_closest_marker('graph') is not None:
            item.add_marker('ros')
        (slow if item.get_closest_marker('slow') is not None and not slow_tests_enabled() else selected).append(item)
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = selected
    config._ehra_slow_deselected = len(slow)
    if any(item.get_closest_marker('ros') is not None for item in items):
        import importlib

        for name in REQUIRED_ROS_IMPORTS:
            try:
                importlib.import_module(name)
            except Exception as error:  # noqa: BLE001 - any failure of a required import stops the run
                raise pytest.UsageError(f'required dependency {name!r} does not import ({type(error).__name__}: '
                                        f'{error}); run scripts/setup_venv.sh') from None


def _unexpected_skips(reporter) -> list[str]:
    """Reasons of the skips that fail the run: all of them in CI (EHRA_REQUIRE_ALL_TESTS=1),
    else those not marked optional."""
    strict = os.environ.get('EHRA_REQUIRE_ALL_TESTS', '') not in ('', '0')
    reasons = [report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
               for report in (reporter.stats.get('skipped', []) if reporter is not None else [])]
    return [r for r in reasons if strict or not r.removeprefix('Skipped: ').startswith(OPTIONAL_SKIP_PREFIX)]


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    """pytest-xdist (scripts/test.sh): the workers collect and deselect; the controller reports."""
    deselected = getattr(node, 'workeroutput', {}).get('ehra_slow_deselected', 0)
    node.config._ehra_slow_deselected = max(getattr(node.config, '_ehra_slow_deselected', 0), deselected)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    deselected = getattr(config, '_ehra_slow_deselected', 0)
    if deselected:
        terminalreporter.write_line(f'{deselected} slow tests deselected ({SLOW_ENV}=1 runs them)')
    unexpected = _unexpected_skips(terminalreporter)
    if unexpected:
        terminalreporter.write_line(f'FAILED: {len(unexpected)} unexpected skip(s) (a required dependency or '
                                    f'set-up is missing): {sorted(set(unexpected))}', red=True)


def pytest_sessionfinish(session, exitstatus):
    if hasattr(session.config, 'workeroutput'):    # an xdist worker: tell the controller
        session.config.workeroutput['ehra_slow_deselected'] = getattr(session.config, '_ehra_slow_deselected', 0)
    if _unexpected_skips(session.config.pluginmanager.get_plugin('terminalreporter')):
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


# --- shared runs ----------------------------------------------------------------------------------

class GraphRun:
    """A finished run of scripts/run_rig.sh: its bag and the script's CompletedProcess."""

    def __init__(self, bag: Path, result: subprocess.CompletedProcess):
        self.bag, self.result = bag, result


@pytest.fixture(scope='session')
def case1_abtsmc_graph(tmp_path_factory) -> GraphRun:
    """One recorded 5 s case-1 ABTSMC lockstep graph run (scripts/run_rig.sh), shared by the
    graph, analysis, player and replay tests: covers the 4 s sensor-fault onset and its
    detection.  A failed script fails every test that uses it."""
    from ehra_ros.ros.dds_env import localhost_ros_env, pick_free_domain_id

    bag = tmp_path_factory.mktemp('shared_graph') / 'case1_abtsmc'
    result = subprocess.run(['bash', str(REPO / 'scripts' / 'run_rig.sh'), '--case', '1', '--controller', 'abtsmc',
                             '--duration', str(GRAPH_RUN_DURATION_S), '--bag', str(bag)],
                            env=localhost_ros_env(pick_free_domain_id()), capture_output=True, text=True, timeout=300)
    assert result.returncode == 0 and (bag / 'metadata.yaml').exists(), \
        f'run_rig.sh exited {result.returncode}: {result.stdout[-2000:]}{result.stderr[-3000:]}'
    return GraphRun(bag, result)


@pytest.fixture(scope='session')
def case1_abtsmc_graph_bag(case1_abtsmc_graph) -> Path:
    return case1_abtsmc_graph.bag


@pytest.fixture(scope='session')
def paper_runs():
    """The 1 ms paper table's 15 in-process runs {(case, controller): RunResult}, computed once
    per session (as `ehra sim --table` computes them) and shared by every test that reads a
    paper case."""
    from ehra_ros.cli.readme_sections import paper_table_runs

    return paper_table_runs()
