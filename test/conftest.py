"""Shared pytest fixtures.

Every test that touches DDS gets its own ROS_DOMAIN_ID (so tests, parallel
pytest runs and other work on this machine cannot see each other's topics) and
runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (no traffic leaves loopback).
"""

import itertools
import os
import signal
import subprocess
import threading
import time
import uuid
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


#: Per-test time limits [s] (pytest-timeout, signal method: the test fails with its stack and its
#: fixtures' finalizers still run, so the processes it started are stopped).  setup.cfg's
#: ``timeout`` is the in-process default; these apply unless a test sets its own
#: ``@pytest.mark.timeout``.  A fixture's set-up counts in the first test that uses it.
GRAPH_TEST_TIMEOUT_S = 600
SLOW_TEST_TIMEOUT_S = 3600


def _add_default_timeout(item) -> None:
    if item.get_closest_marker('timeout') is not None:
        return
    if item.get_closest_marker('slow') is not None:
        item.add_marker(pytest.mark.timeout(SLOW_TEST_TIMEOUT_S))
    elif item.get_closest_marker('graph') is not None:
        item.add_marker(pytest.mark.timeout(GRAPH_TEST_TIMEOUT_S))


def pytest_collection_modifyitems(config, items):
    """`graph` implies `ros`; `slow` tests are deselected unless EHRA_SLOW_TESTS=1; the ROS
    imports are checked once if any selected test needs them; graph and slow tests get their
    longer time limits."""
    if config.pluginmanager.hasplugin('xdist'):
        _group_for_xdist(items)
    selected, slow = [], []
    for item in items:
        if item.get_closest_marker('graph') is not None:
            item.add_marker('ros')
        _add_default_timeout(item)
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


# --- the processes a test starts -----------------------------------------------------------------
# Every process started while a test runs carries PROCESS_TOKEN_ENV=<a token of that test> in its
# environment (inherited, and added by the Popen wrapper below to an explicit ``env``); after the
# test, whatever still holds the token is stopped (SIGTERM, then SIGKILL), passed or failed, hung
# or timed out.  That reaches the nodes run_rig.sh starts in sessions of their own too.  Processes
# of session and module fixtures carry the session's token instead, stopped at the session's end.
PROCESS_TOKEN_ENV = 'EHRA_TEST_PROCESS_TOKEN'
#: A test's token starts so (the session's with 'session-').
TEST_TOKEN_PREFIX = 'test-'
#: Node executables (setup.py's console scripts), as a path's last part or an `-m` module.
NODE_EXECUTABLES = ('plant', 'fault_injector', 'fdi', 'controller', 'recorder', 'player')
NODE_MODULE_PREFIX = 'ehra_ros.nodes.'
#: Node processes of the tests themselves.
TEST_NODE_SCRIPTS = ('rogue_node.py',)
#: Helpers this (pytest's) process starts at its first need and keeps until it exits, whichever
#: test that was in: not a test's leftover.
PROCESS_LIFETIME_HELPERS = ('from multiprocessing.resource_tracker import', 'from multiprocessing.forkserver import')
#: Seconds a leftover process gets to exit on SIGTERM before SIGKILL, and then to vanish.
LEFTOVER_TERM_S, LEFTOVER_KILL_S = 3.0, 2.0
#: How often a non-`graph` test's children are checked for node processes among their descendants.
NODE_POLL_S = 0.05


#: What the code of a ``python -c`` child says when it makes a ROS node of its own.
NODE_CODE_MARKS = ('create_node(', '(Node)', 'run_node(')


def is_node_command(argv) -> bool:
    """True for the command line of a node process: a node executable (its path, or python
    running it, or ``ros2 run ehra_ros <node>``), ``-m ehra_ros.nodes.<node>``, a test's rogue
    node, or ``python -c`` code that makes an rclpy node."""
    argv = [str(arg) for arg in (argv if isinstance(argv, (list, tuple)) else [argv])]
    if len(argv) >= 3 and argv[1] == '-c' and Path(argv[0]).name.startswith('python') \
            and any(mark in argv[2] for mark in NODE_CODE_MARKS):
        return True
    head = argv[:4]
    names = [Path(arg).name for arg in head]
    if any(name in NODE_EXECUTABLES and ('/' in arg) for name, arg in zip(names, head)):
        return True
    if any(name in TEST_NODE_SCRIPTS for name in names):
        return True
    if any(arg.startswith(NODE_MODULE_PREFIX) for arg in head):
        return True
    return len(argv) >= 4 and names[0] == 'ros2' and argv[1] == 'run' and argv[2] == 'ehra_ros' \
        and argv[3] in NODE_EXECUTABLES


def processes_with_token(token: str) -> dict[int, list[str]]:
    """{pid: command line} of the live processes whose environment holds ``token`` (zombies have
    none), but PROCESS_LIFETIME_HELPERS."""
    marker = f'{PROCESS_TOKEN_ENV}={token}'.encode()
    found = {}
    me = os.getpid()
    for entry in os.listdir('/proc'):
        if not entry.isdigit() or int(entry) == me:
            continue
        try:
            if marker not in (Path('/proc') / entry / 'environ').read_bytes().split(b'\0'):
                continue
            command = (Path('/proc') / entry / 'cmdline').read_bytes().split(b'\0')
        except OSError:
            continue
        command = [part.decode(errors='replace') for part in command if part]
        if not any(helper in part for part in command for helper in PROCESS_LIFETIME_HELPERS):
            found[int(entry)] = command
    return found


def stop_processes_with_token(token: str) -> dict[int, list[str]]:
    """Stop every process holding ``token``: SIGTERM, LEFTOVER_TERM_S to exit, then SIGKILL.
    Returns the ones found ({pid: command line})."""
    found = processes_with_token(token)
    if not found:
        return found
    for sig, grace in ((signal.SIGTERM, LEFTOVER_TERM_S), (signal.SIGKILL, LEFTOVER_KILL_S)):
        for pid in processes_with_token(token):
            try:
                os.kill(pid, sig)
            except OSError:
                pass
        deadline = time.monotonic() + grace
        while processes_with_token(token) and time.monotonic() < deadline:
            time.sleep(0.05)
        if not processes_with_token(token):
            break
    return found


_original_popen_init = subprocess.Popen.__init__
#: The test running now (None between tests): the Popen wrapper checks its markers.
_current = {'item': None, 'watch': None}


class _NodeWatch:
    """While a test that is not `graph` runs, looks every NODE_POLL_S for a node process among the
    processes holding its token (a node started by a child, e.g. `ehra replay-fdi` in a process
    of its own); started by the first process that test starts."""

    def __init__(self, token: str):
        self.token, self.found = token, {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='ehra-node-watch', daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.check()
            self._stop.wait(NODE_POLL_S)

    def check(self) -> None:
        for pid, command in processes_with_token(self.token).items():
            if is_node_command(command):
                self.found.setdefault(pid, command)

    def close(self) -> dict:
        self._stop.set()
        self._thread.join(timeout=5)
        self.check()
        return self.found


class NodeInNonGraphTest(AssertionError):
    """A test not marked `graph` started a node process (setup.cfg's markers)."""


def _not_graph_message(item, command) -> str:
    return (f'{item.nodeid} starts a node process but is not marked graph (setup.cfg: a test that '
            f'starts node processes is `graph`): {" ".join(str(a) for a in command)[:300]}')


def _popen_init(self, args, *positional, **keywords):
    """subprocess.Popen.__init__ that keeps the test's token in an explicit ``env`` and refuses a
    node process in a test that is not `graph`."""
    token = os.environ.get(PROCESS_TOKEN_ENV)
    if token is not None and keywords.get('env') is not None and PROCESS_TOKEN_ENV not in keywords['env']:
        keywords['env'] = dict(keywords['env'], **{PROCESS_TOKEN_ENV: token})
    item = _current['item']
    if item is not None and item.get_closest_marker('graph') is None:
        command = args if isinstance(args, (list, tuple)) else [args]
        if is_node_command(command):
            raise NodeInNonGraphTest(_not_graph_message(item, command))
        if _current['watch'] is None and (token or '').startswith(TEST_TOKEN_PREFIX):
            _current['watch'] = _NodeWatch(token)
    _original_popen_init(self, args, *positional, **keywords)


subprocess.Popen.__init__ = _popen_init


def _is_xdist_controller(config) -> bool:
    return not hasattr(config, 'workerinput') and getattr(config.option, 'numprocesses', None) not in (None, 0)


def pytest_configure(config):
    """The session's token (each xdist worker its own), for the processes of session and module fixtures."""
    if not _is_xdist_controller(config):
        config._ehra_session_token = f'session-{uuid.uuid4().hex}'
        os.environ[PROCESS_TOKEN_ENV] = config._ehra_session_token


def pytest_unconfigure(config):
    token = getattr(config, '_ehra_session_token', None)
    if token is not None:
        stop_processes_with_token(token)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _current['item'] = item
    try:
        yield
    finally:
        _current['item'] = None


@pytest.fixture(autouse=True)
def _processes_of_the_test(request):
    """Gives the test's processes its token; afterwards stops those still running (a leftover of a
    passed test also fails it) and fails a test not marked `graph` that had a node process
    among them."""
    before = os.environ.get(PROCESS_TOKEN_ENV)
    token = f'{TEST_TOKEN_PREFIX}{uuid.uuid4().hex}'
    os.environ[PROCESS_TOKEN_ENV] = token
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(PROCESS_TOKEN_ENV, None)
        else:
            os.environ[PROCESS_TOKEN_ENV] = before
        watch, _current['watch'] = _current['watch'], None
        nodes = watch.close() if watch is not None else {}
        left = stop_processes_with_token(token)
    if nodes:
        pytest.fail(_not_graph_message(request.node, next(iter(nodes.values()))), pytrace=False)
    call = getattr(request.node, 'rep_call', None)
    if left and call is not None and call.passed:
        pytest.fail(f'{request.node.nodeid} left {len(left)} process(es) running (stopped now): '
                    + '; '.join(f'{pid}: {" ".join(command)[:200]}' for pid, command in left.items()),
                    pytrace=False)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Keeps each phase's report on the item (rep_setup, rep_call) for the fixture above."""
    outcome = yield
    report = outcome.get_result()
    setattr(item, f'rep_{report.when}', report)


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

    from helpers import processes_on_domain

    bag = tmp_path_factory.mktemp('shared_graph') / 'case1_abtsmc'
    domain_id = pick_free_domain_id()
    try:
        result = subprocess.run(['bash', str(REPO / 'scripts' / 'run_rig.sh'), '--case', '1', '--controller', 'abtsmc',
                                 '--duration', str(GRAPH_RUN_DURATION_S), '--bag', str(bag)],
                                env=localhost_ros_env(domain_id), capture_output=True, text=True, timeout=300)
    except BaseException:   # a run cut short (its time-out, the test's) leaves no node of its own sessions behind
        for pid in processes_on_domain(domain_id):
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        raise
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
