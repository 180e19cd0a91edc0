"""ehra_ros.ros.parameters (declaration, validation), ehra_ros.ros.life_cycle (run_node, executors)."""

import os
import re
import signal
import subprocess
import sys
import tempfile
import textwrap
import time

import pytest

import rclpy  # noqa: E402 (a required dependency: conftest fails the run if it is missing)

pytestmark = pytest.mark.ros

from rclpy.parameter import Parameter  # noqa: E402

from ehra_ros.ros.life_cycle import make_executor
from ehra_ros.ros.parameters import ParameterError, ParameterSpec, declare_parameters
from ehra_ros.ros.qos import LATCHED_QOS
from helpers import wait_for_output_line  # noqa: E402

SPECS = (
    ParameterSpec('gain', 1.5, 'controller gain [-]', min=0.0, max=10.0),
    ParameterSpec('steps', 100, 'number of steps [-]', min=1, max=1000),
    ParameterSpec('label', 'run', 'run label'),
    ParameterSpec('enabled', True, 'switch'),
)


@pytest.fixture
def context(ros_domain_id):
    ros_context = rclpy.Context()
    rclpy.init(context=ros_context, domain_id=ros_domain_id)
    yield ros_context
    rclpy.try_shutdown(context=ros_context)


def make_node(context, **overrides):
    return rclpy.create_node(
        'param_test', context=context,
        parameter_overrides=[Parameter(name, value=value) for name, value in overrides.items()])


def test_defaults_and_descriptors(context):
    node = make_node(context)
    assert declare_parameters(node, SPECS) == {
        'gain': 1.5, 'steps': 100, 'label': 'run', 'enabled': True}
    descriptor = node.describe_parameter('gain')
    assert descriptor.description == 'controller gain [-]'
    assert descriptor.floating_point_range[0].to_value == 10.0
    assert node.describe_parameter('steps').integer_range[0].from_value == 1
    node.destroy_node()


def test_integer_override_of_float_parameter_is_accepted(context):
    node = make_node(context, gain=3)
    assert declare_parameters(node, SPECS)['gain'] == 3.0
    node.destroy_node()


@pytest.mark.parametrize('name, value, allowed', [
    ('gain', 11.0, 'float in [0.0, 10.0]'),
    ('steps', 0, 'int in [1, 1000]'),
    ('gain', 'fast', 'float in [0.0, 10.0]'),
    ('label', 3, 'any str'),
])
def test_bad_override_raises_one_clear_message(context, name, value, allowed):
    node = make_node(context, **{name: value})
    with pytest.raises(ParameterError) as error:
        declare_parameters(node, SPECS)
    message = str(error.value)
    assert "node 'param_test'" in message
    assert f"parameter '{name}' = {value!r}" in message
    assert allowed in message
    node.destroy_node()


def test_make_executor_kinds(context):
    from rclpy.executors import SingleThreadedExecutor
    assert isinstance(make_executor('default', context=context), SingleThreadedExecutor)
    # Jazzy's rclpy (7.1) has the events executor; the nodes' per-message cost is measured on it,
    # so a failed import must not fall back to the single-threaded one unnoticed.
    assert type(make_executor('auto', context=context)).__name__ == 'EventsExecutor'
    with pytest.raises(ValueError):
        make_executor('fastest')
    assert LATCHED_QOS.durability.name == 'TRANSIENT_LOCAL'


NODE_SCRIPT = textwrap.dedent('''
    import sys
    from rclpy.node import Node
    from std_msgs.msg import String
    from ehra_ros.ros.life_cycle import request_shutdown, run_node
    from ehra_ros.ros.parameters import ParameterSpec, declare_parameters

    class Probe(Node):
        NODE_NAME = 'probe'

        def __init__(self):
            super().__init__(self.NODE_NAME)
            self.params = declare_parameters(self, [
                ParameterSpec('stop_after_s', 0.0, 'self-stop after [s], 0 = never', min=0.0),
                ParameterSpec('exit_code_on_stop', 0, 'exit code of a self-stop', min=0, max=9)])
            if self.params['stop_after_s'] > 0:
                self.create_timer(self.params['stop_after_s'], self.stop)
            self.create_timer(0.05, lambda: print('SPINNING', flush=True))
            publisher = self.create_publisher(String, '/probe/chatter', 10)  # reliable
            self.create_timer(0.05, lambda: publisher.publish(String(data='hello')))

        def stop(self):
            request_shutdown(self, self.params['exit_code_on_stop'])

        def finalize(self):
            print('FINALIZED', flush=True)

    sys.exit(run_node(Probe))
''')


def run_probe(*parameters, stop_signal=None):
    command = [sys.executable, '-c', NODE_SCRIPT, '--ros-args']
    for parameter in parameters:
        command += ['-p', parameter]
    with tempfile.TemporaryFile('w+') as stdout_file:      # polled: a silent probe cannot hang the test
        process = subprocess.Popen(command, stdout=stdout_file, stderr=subprocess.PIPE, text=True,
                                   env=dict(os.environ))
        if stop_signal is not None:
            deadline = time.monotonic() + 10
            while 'SPINNING' not in _read_all(stdout_file) and time.monotonic() < deadline:
                time.sleep(0.02)
            process.send_signal(stop_signal)
        _, stderr = process.communicate(timeout=15)
        return process.returncode, _read_all(stdout_file), stderr


def _read_all(stream) -> str:
    stream.seek(0)
    return stream.read()


@pytest.mark.graph
@pytest.mark.parametrize('stop_signal', [signal.SIGINT, signal.SIGTERM])
def test_run_node_signal_finalizes_once(ros_domain_id, stop_signal):
    code, stdout, stderr = run_probe(stop_signal=stop_signal)
    assert code == 0, stderr
    assert stdout.count('FINALIZED') == 1
    assert 'Traceback' not in stderr


@pytest.mark.graph
def test_run_node_self_requested_stop_uses_exit_code(ros_domain_id):
    code, stdout, stderr = run_probe('stop_after_s:=0.2', 'exit_code_on_stop:=3')
    assert code == 3, stderr
    assert stdout.count('FINALIZED') == 1


@pytest.mark.graph
def test_run_node_parameter_error_exit_2(ros_domain_id):
    code, stdout, stderr = run_probe('exit_code_on_stop:=42')
    assert code == 2
    assert stderr.strip() == ("probe: error: node 'probe': parameter 'exit_code_on_stop' = 42 "
                              'is invalid; allowed: int in [0, 9]')
    assert 'FINALIZED' not in stdout


LISTENER_SCRIPT = textwrap.dedent('''
    import rclpy
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node('listener')
    node.create_subscription(String, '/probe/chatter', lambda msg: print('RECEIVED', flush=True), 10)
    rclpy.spin(node)
''')


@pytest.mark.graph
@pytest.mark.timing
def test_samples_a_frozen_subscriber_never_acknowledged_are_reported_at_exit(ros_domain_id):
    """A node whose reliable samples are unacknowledged when it exits says so (data may be lost)."""
    probe = subprocess.Popen([sys.executable, '-c', NODE_SCRIPT], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env=dict(os.environ))
    listener = subprocess.Popen([sys.executable, '-c', LISTENER_SCRIPT], stdout=subprocess.PIPE, text=True,
                                env=dict(os.environ))
    try:
        assert wait_for_output_line(listener.stdout, 'RECEIVED', 20.0), 'the listener received nothing'
        listener.send_signal(signal.SIGSTOP)  # matched, alive, and never acknowledging again
        time.sleep(0.2)
        probe.send_signal(signal.SIGINT)
        _, stderr = probe.communicate(timeout=15)
    finally:
        listener.kill()
        listener.wait()
        probe.kill()
    assert probe.returncode == 0, stderr
    assert '[probe] samples not acknowledged within 2.0 s on /probe/chatter' in stderr


@pytest.mark.graph
def test_fastdds_profile_is_used_and_parses(ros_domain_id):
    from ehra_ros.ros.dds_env import fastdds_profile_path, localhost_ros_env

    env = localhost_ros_env(ros_domain_id, base={k: v for k, v in os.environ.items()
                                                 if 'PROFILES_FILE' not in k})
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(fastdds_profile_path())

    def fastdds_output(profile: str) -> str:  # Fast DDS prints its XML parser errors on stdout
        run = subprocess.run([sys.executable, '-c', NODE_SCRIPT, '--ros-args', '-p', 'stop_after_s:=0.2'],
                             env={**env, 'FASTRTPS_DEFAULT_PROFILES_FILE': profile}, capture_output=True,
                             text=True, timeout=30)
        assert run.returncode == 0, run.stderr
        return run.stdout + run.stderr

    assert 'XMLPARSER' not in fastdds_output(env['FASTRTPS_DEFAULT_PROFILES_FILE'])
    assert 'XMLPARSER' in fastdds_output(os.devnull)  # the check can see a profile Fast DDS rejects


LATE_JOINER_SCRIPT = textwrap.dedent('''
    import time
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    rclpy.init()
    started = time.monotonic()
    node = rclpy.create_node('late_joiner')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    while time.monotonic() - started < 10.0:
        executor.spin_once(timeout_sec=0.02)
        if '/probe/chatter' in dict(node.get_topic_names_and_types()):
            print(f'{time.monotonic() - started:.3f}', flush=True)
            break
    else:
        print('never', flush=True)
''')


@pytest.mark.graph
@pytest.mark.timing
def test_a_node_joining_a_running_graph_discovers_it_within_a_second(ros_domain_id):
    """The profile's 0.5 s participant announcement: a node started after the others (a CLI
    tool, a user's node) learns of them within ~0.5 s.  With Fast DDS's 3 s it took ~2.6 s
    about half the time, so five joiners all within 1.5 s fail ~97 % of runs without it."""
    probe = subprocess.Popen([sys.executable, '-c', NODE_SCRIPT], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    try:
        assert wait_for_output_line(probe.stdout, 'SPINNING', 30.0), 'the probe did not start'
        time.sleep(1.0)  # past its initial announcements: only the periodic ones remain
        delays = []
        for _ in range(5):
            joiner = subprocess.run([sys.executable, '-c', LATE_JOINER_SCRIPT], capture_output=True, text=True,
                                    timeout=30)
            assert joiner.returncode == 0, joiner.stderr
            delays.append(joiner.stdout.strip())
    finally:
        probe.kill()
        probe.wait()
    assert all(delay != 'never' and float(delay) < 1.5 for delay in delays), delays


def test_zombie_shm_segments_are_removed_and_live_or_young_ones_kept(tmp_path):
    """remove_zombie_shm_segments on a stand-in for /dev/shm: only a segment whose lock file
    nobody holds and that is older than the minimum age goes (a live participant holds its
    flock: checked against a real node in the docstring's measurement)."""
    import fcntl
    import os
    import time as time_module

    from ehra_ros.ros.dds_env import remove_zombie_shm_segments

    old = time_module.time() - 3600
    for name in ('dead', 'alive', 'young', 'port7411'):
        segment = tmp_path / f'fastrtps_{name}'
        segment.write_bytes(b'x' * 1000)
        (tmp_path / f'fastrtps_{name}_el').write_bytes(b'')
        if name != 'young':
            for path in (segment, tmp_path / f'fastrtps_{name}_el'):
                os.utime(path, (old, old))
    held = os.open(tmp_path / 'fastrtps_alive_el', os.O_RDWR)
    fcntl.flock(held, fcntl.LOCK_EX)   # as its participant does while it lives
    try:
        assert remove_zombie_shm_segments(tmp_path, min_age_s=60) == (1, 1000)
    finally:
        os.close(held)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        'fastrtps_alive', 'fastrtps_alive_el', 'fastrtps_port7411', 'fastrtps_port7411_el',
        'fastrtps_young', 'fastrtps_young_el']


def test_a_live_participant_holds_its_segment_lock(ros_domain_id):
    """The protocol remove_zombie_shm_segments relies on: while a node lives its segment's
    _el file is flock-ed (so its segment is never taken for a dead one's).  Checked by trying
    the lock, not by removing: a cleanup here could race another test's starting node."""
    import fcntl
    import os

    from std_msgs.msg import String

    from ehra_ros.ros.dds_env import SHM_DIRECTORY

    before = set(SHM_DIRECTORY.glob('fastrtps_*_el'))
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    try:
        node = rclpy.create_node('shm_lock_probe', context=context)
        node.create_publisher(String, '/shm_lock_probe', 10)
        mine = set(SHM_DIRECTORY.glob('fastrtps_*_el')) - before
        mine = {p for p in mine if not p.name.startswith('fastrtps_port')}
        assert mine, 'this participant made no shared-memory segment'
        for lock in mine:
            fd = os.open(lock, os.O_RDWR)
            try:
                with pytest.raises(BlockingIOError):
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            finally:
                os.close(fd)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


class _SlowTeardownNode:
    """A stand-in for a node whose destroy_node (the DDS teardown) takes ``seconds``."""

    def __init__(self, seconds: float):
        self.seconds = seconds

    def get_name(self) -> str:
        return 'slow'

    def destroy_node(self) -> None:
        time.sleep(self.seconds)


def test_a_slow_dds_teardown_is_said_and_a_hung_one_is_cut_short_with_the_nodes_status(monkeypatch, capsys):
    """The node's own stop bound, which run_rig.sh's SIGINT grace must exceed: a teardown over
    SLOW_TEARDOWN_S is said with its duration; one past TEARDOWN_TIMEOUT_S ends the process
    with the node's exit status (in a child: it calls os._exit)."""
    from ehra_ros.ros import life_cycle

    monkeypatch.setattr(life_cycle.rclpy, 'try_shutdown', lambda: None)   # not this process's context
    life_cycle._bounded_teardown(_SlowTeardownNode(0.0), 0)
    assert capsys.readouterr().err == ''
    life_cycle._bounded_teardown(_SlowTeardownNode(life_cycle.SLOW_TEARDOWN_S + 0.2), 0)
    said = re.fullmatch(r'\[slow\] DDS teardown took (\d+\.\d) s', capsys.readouterr().err.strip())
    # its duration as measured: at least the 1.2 s it slept (a loaded machine may add to it)
    assert said and float(said.group(1)) >= life_cycle.SLOW_TEARDOWN_S + 0.2 - 0.05, said
    child = textwrap.dedent('''
        import time
        from ehra_ros.ros import life_cycle
        from test_life_cycle_and_parameters import _SlowTeardownNode
        life_cycle.TEARDOWN_TIMEOUT_S = 0.5
        life_cycle.rclpy.try_shutdown = lambda: None
        life_cycle._bounded_teardown(_SlowTeardownNode(60.0), 3)
        print('returned')
    ''')
    # The child's teardown sleeps 60 s: ending within the 30 s timeout is its being cut short.
    result = subprocess.run([sys.executable, '-c', child], capture_output=True, text=True, timeout=30,
                            cwd=os.path.dirname(__file__))
    assert (result.returncode, result.stdout) == (3, ''), result
    assert result.stderr.strip() == '[slow] DDS teardown did not return within 0.5 s: exiting with status 3 without it'
