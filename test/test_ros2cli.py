"""The node graph under the real ROS 2 command line: upstream ros2cli (jazzy 0.32.2, vendored in
``../shared/vendor``) against a graph that scripts/run_rig.sh starts with ``ros2 run`` from an
ament prefix built by colcon, as on an apt ROS 2 install.

Skipped when ``<repo>/../shared/vendor`` does not exist (a user's machine); where it exists
(developer machines, CI) every failure is a real one.  The session fixture installs ros2cli
into the repo's .venv (unless ``.venv/bin/ros2`` works) and colcon (unless ``.venv/bin/colcon``
works), then builds the package into ``<tmp>/ws/install``; nothing is written into the repo.
By hand, the same steps::

    ../shared/vendor/install_ros2cli.sh .venv
    .venv/bin/python -m pip install colcon-common-extensions
    mkdir -p /tmp/ws/src && ln -s "$PWD" /tmp/ws/src/ehra_ros
    (cd /tmp/ws && PATH="$PWD/.venv/bin:$PATH" colcon build --base-paths src --packages-select ehra_ros)
    PATH="$PWD/.venv/bin:$PATH" bash -c 'source /tmp/ws/install/setup.bash && scripts/run_rig.sh ...'

One realtime run of the graph (RUN_DURATION_S at CONTROL_PERIOD_S, on a ROS_DOMAIN_ID of its own
from pick_free_domain_id, 1..100) is shared by the module: once it steps, the ``cli`` fixture makes all the ``ros2``
calls (at once) and each test checks one of their outputs; the last test ends the run with
SIGINT, as a user ends a realtime run.  The topic names, types and fields checked come from
ehra_ros.ros.contract.  Every ``ros2`` call has a timeout and uses ``--no-daemon`` (``topic hz``
never uses the daemon); the daemon is stopped anyway at the end and no process may be left on
the domain.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VENDOR = REPO.parent / 'shared' / 'vendor'
if not VENDOR.is_dir():
    pytest.skip(f'optional: {VENDOR} does not exist (the vendored ros2cli of developer machines and CI): '
                'no test against the real ros2 command line here', allow_module_level=True)

import yaml  # noqa: E402

# the rig through ros2 run, inspected by ros2cli; timing: `topic hz` measures the realtime pace
# timeout: the first test also waits for the fixtures (ros2cli and colcon installed into .venv,
# the package built) and the run of RUN_DURATION_S + RUN_MARGIN_S.
pytestmark = [pytest.mark.ros, pytest.mark.graph, pytest.mark.timing, pytest.mark.timeout(1200)]

from ehra_ros.ros import contract  # noqa: E402
from helpers import assert_no_orphans, processes_on_domain  # noqa: E402

VENV = REPO / '.venv'
RUN_RIG = REPO / 'scripts' / 'run_rig.sh'
NODES = (*contract.GRAPH_NODES, contract.RECORDER)

#: 200 Hz: the graph at 500 Hz takes most of a 2-core machine and starves the ros2 calls.
CONTROL_PERIOD_S = 0.005
#: Long enough for the ros2 calls on a loaded 2-core machine (one takes 2-10 s there).
RUN_DURATION_S = 90.0
#: One ros2 call; the run itself gets RUN_DURATION_S + RUN_MARGIN_S.
CLI_TIMEOUT_S = 60.0
RUN_MARGIN_S = 90.0
#: `ros2 topic hz` prints a rate each second once messages flow: HZ_REPORTS of them (the last
#: averages over all the messages it got), at most HZ_TIMEOUT_S after it started.
HZ_REPORTS = 3
HZ_TIMEOUT_S = 40.0
#: ros2 topic hz may report less than 1/T on a noisy machine (realtime: not much more).
HZ_MIN_FRACTION = 0.5


# --- the environment: ros2cli + colcon in .venv, ehra_ros built into an ament prefix ---------
def _clean_env() -> dict:
    """os.environ without any sourced ROS workspace, .venv/bin first on PATH."""
    env = dict(os.environ)
    for name in ('AMENT_PREFIX_PATH', 'COLCON_PREFIX_PATH', 'PYTHONPATH', 'CMAKE_PREFIX_PATH'):
        env.pop(name, None)
    env['PATH'] = f'{VENV / "bin"}{os.pathsep}{env.get("PATH", "")}'
    return env


def _run(command, env, timeout, cwd=None) -> subprocess.CompletedProcess:
    """subprocess.run in a session of its own, as run_rig.sh starts the nodes: a timeout kills the
    whole group, and (with the kernel's autogroup scheduling) the call gets a CPU share of its own
    instead of splitting this session's among calls made at once."""
    process = subprocess.Popen(command, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               stdin=subprocess.DEVNULL, text=True, start_new_session=True)
    try:
        stdout, stderr = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.communicate()
        raise
    return subprocess.CompletedProcess(command, process.returncode, stdout, stderr)


def _works(command, env) -> bool:
    if not Path(command[0]).exists():
        return False
    try:
        return _run(command, env, timeout=60).returncode == 0
    except subprocess.TimeoutExpired:
        return False


def _tail(result) -> str:
    return f'exit {result.returncode}\nstdout: {result.stdout[-2000:]}\nstderr: {result.stderr[-3000:]}'


@dataclass
class AmentPrefix:
    workspace: Path
    setup_bash: Path
    prefix: Path           # <ws>/install/ehra_ros
    env: dict              # the environment after `source <ws>/install/setup.bash`
    seconds: dict = field(default_factory=dict)


@pytest.fixture(scope='session')
def ament_prefix(tmp_path_factory) -> AmentPrefix:
    env = _clean_env()
    seconds = {}
    start = time.monotonic()
    if not _works([str(VENV / 'bin' / 'ros2'), '--help'], env):
        result = _run(['bash', str(VENDOR / 'install_ros2cli.sh'), str(VENV)], env, timeout=600)
        assert result.returncode == 0, 'install_ros2cli.sh failed: ' + _tail(result)
    seconds['ros2cli'] = time.monotonic() - start

    start = time.monotonic()
    if not _works([str(VENV / 'bin' / 'colcon'), '--help'], env):
        result = _run([str(VENV / 'bin' / 'python'), '-m', 'pip', 'install', '-q', 'colcon-common-extensions'],
                      env, timeout=600)
        assert result.returncode == 0, 'pip install colcon-common-extensions failed: ' + _tail(result)
    seconds['colcon'] = time.monotonic() - start

    # src/ehra_ros is a symlink to the repo: colcon finds the one package there and does not
    # descend into it (.venv, bags/ are not crawled); the build writes only under <ws>.
    start = time.monotonic()
    workspace = tmp_path_factory.mktemp('ros2cli') / 'ws'
    (workspace / 'src').mkdir(parents=True)
    (workspace / 'src' / 'ehra_ros').symlink_to(REPO, target_is_directory=True)
    before = {name: (REPO / name).exists() for name in ('build', 'install', 'log')}
    build_env = dict(env, COLCON_HOME=str(workspace / '.colcon_home'))   # no user defaults.yaml
    result = _run([str(VENV / 'bin' / 'colcon'), 'build', '--base-paths', 'src', '--packages-select', 'ehra_ros'],
                  build_env, timeout=300, cwd=workspace)
    assert result.returncode == 0, 'colcon build failed: ' + _tail(result)
    assert {name: (REPO / name).exists() for name in before} == before, 'colcon wrote into the repo'
    seconds['colcon build'] = time.monotonic() - start

    setup_bash = workspace / 'install' / 'setup.bash'
    result = _run(['bash', '-c', 'source "$1" >/dev/null && env -0', 'bash', str(setup_bash)], env, timeout=60)
    assert result.returncode == 0, _tail(result)
    sourced = dict(item.split('=', 1) for item in result.stdout.split('\0') if '=' in item)
    for name in ('PWD', 'OLDPWD', 'SHLVL', '_'):
        sourced.pop(name, None)
    prefix = workspace / 'install' / 'ehra_ros'
    assert sourced['AMENT_PREFIX_PATH'].split(os.pathsep)[0] == str(prefix)
    result = _run(['ros2', 'pkg', 'prefix', 'ehra_ros'], sourced, timeout=CLI_TIMEOUT_S)
    assert result.returncode == 0 and result.stdout.strip() == str(prefix), _tail(result)
    print(f'\nros2cli fixture: {", ".join(f"{k} {v:.1f} s" for k, v in seconds.items())}')
    return AmentPrefix(workspace, setup_bash, prefix, sourced, seconds)


# --- the run -----------------------------------------------------------------------------
def _free_domain_id() -> int:
    """A domain id in 1..100 (their DDS ports lie below the kernel's ephemeral range) that no
    process uses or names in its environment, as the other graph tests take theirs: this module's
    run cannot meet their graphs (nor a developer's run_rig.sh) even when they run at once."""
    from ehra_ros.ros.dds_env import pick_free_domain_id

    domain_id = pick_free_domain_id()
    assert not processes_on_domain(domain_id), f'ROS_DOMAIN_ID {domain_id} is in use'
    return domain_id


@dataclass
class Rig:
    process: subprocess.Popen
    env: dict
    domain_id: int
    bag: Path
    stdout_path: Path
    stderr_path: Path
    prefix: Path
    returncode: int | None = None

    @property
    def logs(self) -> Path:
        return Path(f'{self.bag}.logs')

    def output(self) -> tuple[str, str]:
        return self.stdout_path.read_text(), self.stderr_path.read_text()

    def ros2(self, *args, timeout=CLI_TIMEOUT_S) -> subprocess.CompletedProcess:
        return _run(['ros2', *args], self.env, timeout=timeout)

    def finish(self, timeout_s: float) -> int:
        """Wait for run_rig.sh to end by itself; SIGINT (then SIGKILL) it after ``timeout_s``."""
        if self.returncode is None:
            try:
                self.returncode = self.process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.process.send_signal(signal.SIGINT)     # the script stops its nodes, closes the bag
                try:
                    self.process.wait(timeout=45)
                except subprocess.TimeoutExpired:
                    os.killpg(self.process.pid, signal.SIGKILL)
                    self.process.wait(timeout=10)
                self.returncode = None
                raise AssertionError(f'run_rig.sh did not finish within {timeout_s:.0f} s; stopped it')
        return self.returncode


def _stop_daemon(env) -> None:
    _run(['ros2', 'daemon', 'stop'], env, timeout=CLI_TIMEOUT_S)


@pytest.fixture(scope='module')
def rig(ament_prefix, tmp_path_factory):
    from ehra_ros.ros.dds_env import localhost_ros_env

    domain_id = _free_domain_id()
    env = localhost_ros_env(domain_id, base=ament_prefix.env)
    directory = tmp_path_factory.mktemp('ros2cli_run')
    bag = directory / 'case1_pidc'
    stdout_path, stderr_path = directory / 'run_rig.stdout', directory / 'run_rig.stderr'
    command = ['bash', str(RUN_RIG), '--case', '1', '--controller', 'pidc', '--mode', 'realtime',
               '--control-period', str(CONTROL_PERIOD_S), '--duration', str(RUN_DURATION_S), '--bag', str(bag)]
    with open(stdout_path, 'w') as stdout, open(stderr_path, 'w') as stderr:
        # SIGINT at its default, as from a user's shell (a test process may have it ignored, which
        # the script would inherit and could not trap).
        process = subprocess.Popen(command, env=env, cwd=REPO, stdout=stdout, stderr=stderr,
                                   stdin=subprocess.DEVNULL, start_new_session=True,
                                   preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    rig = Rig(process, env, domain_id, bag, stdout_path, stderr_path, ament_prefix.prefix)
    try:
        # every node up and matched: the plant starts stepping (realtime from here on)
        plant_log = rig.logs / 'plant.log'
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and process.poll() is None:
            if plant_log.exists() and 'all nodes ready: stepping' in plant_log.read_text():
                break
            time.sleep(0.2)
        else:
            raise AssertionError('the graph did not start stepping: ' + '\n'.join(rig.output())[-4000:])
        yield rig
    finally:
        if rig.returncode is None:
            try:
                rig.finish(RUN_DURATION_S + RUN_MARGIN_S)
            except AssertionError:
                pass
        _stop_daemon(env)
        for pid in processes_on_domain(domain_id):  # only ours: nothing else was on this domain
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


# --- the ros2 calls, while the graph runs -----------------------------------------------------
# Mostly at once (threads, one ros2 process each, each in a session of its own): on a loaded
# 2-core machine one call takes several seconds, most of it waiting for CPU and discovery, and
# one after another they would outlast a run of reasonable length.
def _node_list(rig) -> subprocess.CompletedProcess:
    """`ros2 node list`, repeated until the whole graph is discovered (for 30 s at most)."""
    expected = {f'/{name}' for name in NODES}
    deadline = time.monotonic() + 30
    while True:
        result = rig.ros2('node', 'list', '--no-daemon', '--spin-time', '2.0')
        if result.returncode != 0 or expected <= set(result.stdout.split()) or time.monotonic() > deadline:
            return result


def _topic_list(rig) -> subprocess.CompletedProcess:
    """`ros2 topic list -t`, repeated (3 times at most) until every contract topic is listed."""
    for _ in range(3):
        result = rig.ros2('topic', 'list', '-t', '--no-daemon', '--spin-time', '2.0')
        if result.returncode != 0 or all(t.name in result.stdout.split() for t in contract.TOPICS):
            break
    return result


def _echo(topic_name):
    """`ros2 topic echo --once` with the contract's type: it subscribes at once (without the type
    it gives up if its first second of discovery has not seen the topic yet)."""
    def call(rig):
        return rig.ros2('topic', 'echo', '--once', '--no-daemon', '--timeout', '20', topic_name,
                        contract.topic(topic_name).msgtype)
    return call


def _param_describe(rig):
    return rig.ros2('param', 'describe', '/plant', 'control_period_s', '--no-daemon', '--timeout', '20')


def _param_get_set_get(rig):
    get = ('param', 'get', '/fault_injector', 'leakage.enabled', '--no-daemon', '--timeout', '20')
    return (rig.ros2(*get),
            rig.ros2('param', 'set', '/fault_injector', 'leakage.enabled', 'true', '--no-daemon', '--timeout', '20'),
            rig.ros2(*get))


def _topic_hz(rig) -> str:
    """`ros2 topic hz` until it has printed HZ_REPORTS rates (or HZ_TIMEOUT_S), stopped with
    SIGINT as by Ctrl-C: its output (stdout and stderr)."""
    import threading

    process = subprocess.Popen(['ros2', 'topic', 'hz', '--spin-time', '1.0', HZ_TOPIC], env=rig.env,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
                               start_new_session=True)
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(process.stdout), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + HZ_TIMEOUT_S
        while (time.monotonic() < deadline and process.poll() is None
               and sum('average rate:' in line for line in lines) < HZ_REPORTS):
            time.sleep(0.2)
        process.send_signal(signal.SIGINT)
        process.wait(timeout=20)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=10)
        reader.join(timeout=10)
    return ''.join(lines)


ECHOED = (contract.RAW_JOINT_STATE, contract.MEASURED_CHAMBER_1_PRESSURE)
HZ_TOPIC = contract.VALVE_COMMAND
#: Made at once, while two lanes make their calls one at a time (`node list` until the whole
#: graph is seen; param get, set, get); `topic hz` comes last, alone: its rate is the graph's
#: pace, and ros2 processes starting beside it (~1 s of CPU each) slow the graph and the reader
#: down (it read 90 Hz of 200 on a slow day while the param lane was still running).
PROBES = {'topic list': _topic_list, 'param describe': _param_describe,
          **{f'echo {name}': _echo(name) for name in ECHOED}}
LANES = {'node list': _node_list, 'param get/set/get': _param_get_set_get}


@dataclass
class CliResults:
    results: dict          # probe name -> its result, or the exception it raised
    seconds: dict          # probe name -> wall time [s]
    graph_command_lines: list
    still_running_after: dict   # probe name -> run_rig.sh was still running when it ended

    def __getitem__(self, name):
        result = self.results[name]
        if isinstance(result, BaseException):
            raise result
        assert self.still_running_after[name], f'the run ended before `{name}` did (a machine too slow for ' \
            f'RUN_DURATION_S = {RUN_DURATION_S}? wall times {self.seconds}); its result: {str(result)[-2000:]}'
        return result


@pytest.fixture(scope='module')
def cli(rig) -> CliResults:
    from concurrent.futures import ThreadPoolExecutor

    command_lines = []
    for pid in processes_on_domain(rig.domain_id):
        try:
            command_lines.append([w.decode() for w in Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0') if w])
        except OSError:
            continue
    results, seconds, running = {}, {}, {}

    def timed(name, probe):
        start = time.monotonic()
        try:
            results[name] = probe(rig)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the test that reads it
            results[name] = exc
        seconds[name] = round(time.monotonic() - start, 1)
        running[name] = rig.process.poll() is None

    start = time.monotonic()
    with ThreadPoolExecutor(max_workers=len(PROBES) + len(LANES)) as pool:
        lanes = [pool.submit(timed, name, probe) for name, probe in LANES.items()]
        for future in [pool.submit(timed, name, probe) for name, probe in PROBES.items()]:
            future.result()
        for future in lanes:
            future.result()
        timed('topic hz', _topic_hz)
    print(f'\nros2 calls: {time.monotonic() - start:.1f} s in all; {seconds}')
    return CliResults(results, seconds, command_lines, running)


def _tail_of(results) -> str:
    return '\n'.join(_tail(r) for r in (results if isinstance(results, tuple) else (results,)))


def test_nodes_were_started_by_ros2_run_from_the_ament_prefix(rig, cli):
    _, stderr = rig.output()
    assert "ehra rig: nodes started as 'ros2 run ehra_ros <node>'" in stderr, stderr
    assert f'parameters from {rig.prefix / "share" / "ehra_ros" / "config"}' in stderr, stderr
    words = cli.graph_command_lines
    for node in NODES:
        # `ros2 run` itself (python .venv/bin/ros2 run ...), and the executable it started:
        # the colcon-installed one, not .venv/bin/<node>
        assert [str(VENV / 'bin' / 'ros2'), 'run', 'ehra_ros', node] in [w[1:5] for w in words], (node, words)
        assert str(rig.prefix / 'lib' / 'ehra_ros' / node) in [w[1] for w in words if len(w) > 1], (node, words)


def test_ros2_node_list_shows_the_graph(cli):
    result = cli['node list']
    assert result.returncode == 0, _tail(result)
    assert set(result.stdout.split()) == {f'/{name}' for name in NODES}, result.stdout


def test_ros2_topic_list_has_every_contract_topic_with_its_type(cli):
    result = cli['topic list']
    assert result.returncode == 0, _tail(result)
    listed = {}
    for line in result.stdout.splitlines():
        match = re.fullmatch(r'(\S+) \[(.*)\]', line.strip())
        if match:
            listed[match.group(1)] = sorted(t.strip() for t in match.group(2).split(','))
    expected = {t.name: [t.msgtype] for t in contract.TOPICS}
    missing = sorted(set(expected) - set(listed))
    mistyped = {name: (listed[name], types) for name, types in expected.items()
                if name in listed and listed[name] != types}
    unknown = sorted(name for name in listed if contract.is_recorded(name) and name not in expected)
    assert (missing, mistyped, unknown) == ([], {}, []), f'live graph: {listed}'


def _field(message: dict, dotted: str):
    value = message
    for key in dotted.split('.'):
        assert isinstance(value, dict) and key in value, (dotted, message)
        value = value[key]
    return value


@pytest.mark.parametrize('topic_name', ECHOED)
def test_ros2_topic_echo_once_prints_a_stamped_sensor_reading(cli, topic_name):
    assert topic_name in (*contract.RAW_SENSOR_TOPICS, *contract.MEASURED_SENSOR_TOPICS)
    topic = contract.topic(topic_name)
    result = cli[f'echo {topic_name}']
    assert result.returncode == 0 and result.stdout.strip(), _tail(result)
    message = yaml.safe_load(result.stdout.split('\n---')[0])
    assert set(message) == {name.split('.')[0] for name, _ in topic.fields}, message
    for name, meaning in topic.fields:
        value = _field(message, name)
        if name == 'header.stamp':
            assert set(value) == {'sec', 'nanosec'}, value
            time_s = value['sec'] + value['nanosec'] * 1e-9
            assert 0.0 <= time_s <= RUN_DURATION_S, value
            # the sample's time: a whole number of control periods
            assert abs(time_s / CONTROL_PERIOD_S - round(time_s / CONTROL_PERIOD_S)) < 1e-6, value
        elif name == 'header.frame_id':
            assert value == contract.FRAME_ID
        elif name == 'name':
            assert value == [contract.VANE_JOINT]
        elif topic.msgtype == 'sensor_msgs/msg/JointState':   # position, velocity, effort
            assert isinstance(value, list), (name, value)
            assert len(value) == (0 if meaning.startswith('[] ') else 1), (name, meaning, value)
            assert all(isinstance(v, float) for v in value), (name, value)
        else:                                                  # FluidPressure: fluid_pressure, variance
            assert isinstance(value, float), (name, value)


def test_ros2_topic_hz_of_a_step_topic_is_near_the_control_rate(cli):
    assert HZ_TOPIC in contract.STEP_TOPICS
    output = cli['topic hz']
    rates = [float(r) for r in re.findall(r'average rate: ([0-9.]+)', output)]
    assert len(rates) >= HZ_REPORTS, output
    # one-sided: the plant paces the run by the wall clock, a loaded machine only slows it down
    assert rates[-1] >= HZ_MIN_FRACTION / CONTROL_PERIOD_S, output


def test_ros2_param_describe_shows_the_rig_parameter(cli):
    expected = next(p for p in contract.RIG_PARAMETERS if p.name == 'control_period_s')
    result = cli['param describe']
    assert result.returncode == 0, _tail(result)
    lines = [line.strip() for line in result.stdout.splitlines()]
    assert 'Parameter name: control_period_s' in lines, result.stdout
    assert 'Type: double' in lines, result.stdout
    assert f'Description: {expected.description}' in lines, result.stdout
    values = dict(line.split(': ', 1) for line in lines if line.startswith(('Min value:', 'Max value:')))
    assert values and float(values['Min value']) == expected.minimum and \
        float(values['Max value']) == expected.maximum, result.stdout


def test_ros2_param_set_switches_a_fault_at_run_time(rig, cli):
    before, set_, after = results = cli['param get/set/get']
    assert before.returncode == 0 and before.stdout.strip() == 'Boolean value is: False', _tail_of(results)
    assert set_.returncode == 0 and set_.stdout.strip() == 'Set parameter successful', _tail_of(results)
    assert after.returncode == 0 and after.stdout.strip() == 'Boolean value is: True', _tail_of(results)
    assert 'faults reconfigured: leakage.enabled=True' in (rig.logs / 'fault_injector.log').read_text()


# --- after the calls -------------------------------------------------------------------
def test_ctrl_c_after_the_calls_stops_every_node_and_closes_the_bag(rig, cli):
    """A user ends a realtime run early with Ctrl-C: SIGINT to run_rig.sh reaches the nodes
    through their `ros2 run` wrappers; they stop cleanly, the bag is closed, no process is left.
    (Sent once the calls are done rather than waiting out RUN_DURATION_S, which is sized for a
    slow machine; a `ros2 run` node ending by itself at the run's end is test_external_ros2cli's.)"""
    assert rig.process.poll() is None, 'the run ended before the ros2 calls were done: ' + rig.output()[1][-3000:]
    rig.process.send_signal(signal.SIGINT)
    returncode = rig.finish(60)
    stdout, stderr = rig.output()
    assert returncode == 130, stdout[-2000:] + stderr[-4000:]
    assert 'run_rig.sh: interrupted; stopping the nodes' in stderr and f'bag (partial): {rig.bag}' in stderr, stderr
    assert 'exited with' not in stderr, stderr      # every node stopped as asked (status 0 or 130)
    assert 'stopped by signal 2' in (rig.logs / 'plant.log').read_text()
    assert (rig.bag / 'metadata.yaml').is_file()
    from ehra_ros.offline.bag_analysis import read_bag

    recorded = read_bag(rig.bag)
    assert recorded.closed and recorded.counts[HZ_TOPIC] > 100
    _stop_daemon(rig.env)
    assert_no_orphans(rig.domain_id, timeout_s=10.0)
