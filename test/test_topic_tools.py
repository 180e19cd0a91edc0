"""`ehra topic list/echo/hz` against a running publisher node (no ros2cli)."""
from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest
import yaml

pytestmark = [pytest.mark.ros]

from ehra_ros.cli.topic_tools import RateWindow, message_to_dict, to_yaml_text  # noqa: E402
from helpers import wait_for_output_line  # noqa: E402

WALL_RATE_HZ = 100.0
SIM_STEP_S = 0.004           # each tick advances /clock by 4 ms: 250 Hz in sim time
PUBLISHER = textwrap.dedent(f'''
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

    rclpy.init()
    node = rclpy.create_node('topic_tools_test_publisher')
    array = node.create_publisher(Float64MultiArray, '/ehra/test/array', 10)
    clock = node.create_publisher(Clock, '/clock', 10)
    latched = node.create_publisher(String, '/ehra/test/latched', QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    latched.publish(String(data='{{"node": "test"}}'))
    tick = [0]

    def publish():
        tick[0] += 1
        ns = tick[0] * {int(SIM_STEP_S * 1e9)}
        message = Clock()
        message.clock.sec, message.clock.nanosec = divmod(ns, 1_000_000_000)
        clock.publish(message)
        values = Float64MultiArray(data=[ns * 1e-9, 2.5])
        values.layout.dim = [MultiArrayDimension(label='t,x', size=2, stride=2)]
        array.publish(values)

    node.create_timer({1.0 / WALL_RATE_HZ}, publish)
    print('ready', flush=True)
    rclpy.spin(node)
''')


@pytest.fixture
def publisher(ros_domain_id):
    process = subprocess.Popen([sys.executable, '-c', PUBLISHER], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
    if not wait_for_output_line(process.stdout, 'ready', 30.0):
        process.kill()
        raise AssertionError('the publisher did not start: ' + process.communicate()[1])
    yield process
    process.terminate()
    process.wait(timeout=10)


def ehra_topic(*arguments, timeout_s=30):
    return subprocess.run([sys.executable, '-m', 'ehra_ros.cli', 'topic', *arguments], capture_output=True,
                          text=True, timeout=timeout_s)


@pytest.mark.graph
@pytest.mark.timing
def test_list_echo_hz_against_a_running_node(publisher):
    # A node joining a running graph learns of it at the others' next participant announcement
    # (0.5 s with config/fastdds_profile.xml; Fast DDS's 3 s made four 2.5 s lists in a row miss
    # it once in CI): list again until the publisher shows up (at most 4 x 2.5 s); echo and hz
    # wait for it by themselves.
    for _ in range(4):
        listing = ehra_topic('list', '-t', '--discovery-wait', '2.5')
        assert listing.returncode == 0, listing.stderr
        if {'/ehra/test/array [std_msgs/msg/Float64MultiArray]',
                '/ehra/test/latched [std_msgs/msg/String]'} <= set(listing.stdout.splitlines()):
            break
    assert '/ehra/test/array [std_msgs/msg/Float64MultiArray]' in listing.stdout.splitlines()
    assert '/ehra/test/latched [std_msgs/msg/String]' in listing.stdout.splitlines()

    echo = ehra_topic('echo', '/ehra/test/array', '--once')
    assert echo.returncode == 0, echo.stderr
    document, separator = echo.stdout.rsplit('---', 1)
    message = yaml.safe_load(document)
    assert message['data'][1] == 2.5 and message['layout']['dim'][0] == {'label': 't,x', 'size': 2, 'stride': 2}

    latched = ehra_topic('echo', '/ehra/test/latched', '--once')   # transient_local: received after the fact
    assert latched.returncode == 0 and yaml.safe_load(latched.stdout.split('---')[0]) == {'data': '{"node": "test"}'}

    wall = ehra_topic('hz', '/ehra/test/array', '--duration', '1.6')
    assert wall.returncode == 0, wall.stderr
    assert 'average rate' in wall.stdout and '(wall time)' in wall.stdout
    assert_wall_rate(_last_rate(wall.stdout), wall.stdout)

    sim = ehra_topic('hz', '/ehra/test/array', '--clock', 'sim', '--duration', '1.6')
    assert sim.returncode == 0, sim.stderr
    assert '(sim time)' in sim.stdout
    assert _last_rate(sim.stdout) == pytest.approx(1.0 / SIM_STEP_S, rel=0.1)


def test_echo_without_a_publisher_fails_with_a_message(ros_domain_id):
    result = ehra_topic('echo', '/ehra/nobody', '--once', '--timeout', '1.0')
    assert result.returncode == 1 and 'no publisher on /ehra/nobody' in result.stderr


def assert_wall_rate(rate_hz: float, output: str) -> None:
    """About WALL_RATE_HZ; lenient below: a starved publisher's rcl timer skips missed periods
    (the rate reads low, correctly), while reading late callbacks in bursts would read high."""
    assert 0.8 * WALL_RATE_HZ <= rate_hz <= 1.05 * WALL_RATE_HZ, output


def _last_rate(output: str) -> float:
    lines = [line for line in output.splitlines() if line.startswith('average rate:')]
    assert lines, output
    return float(lines[-1].split()[2])


def test_yaml_text_and_rate_window_without_ros_traffic():
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    message = Float64MultiArray(data=[1.0, -0.5])
    message.layout.dim = [MultiArrayDimension(label='a,b', size=2, stride=2)]
    assert yaml.safe_load(to_yaml_text(message_to_dict(message))) == {
        'layout': {'dim': [{'label': 'a,b', 'size': 2, 'stride': 2}], 'data_offset': 0}, 'data': [1.0, -0.5]}
    window = RateWindow(3)
    for t in (0.0, 0.1, 0.2, 0.3, 0.5):
        window.add(t)
    stats = window.statistics()
    assert stats['window'] == 3 and stats['rate_hz'] == pytest.approx(3 / 0.4)


def test_sim_time_of_receipt_goes_by_reception_stamps_not_callback_order():
    from ehra_ros.cli.topic_tools import SimTimeOfReceipt

    stamper = SimTimeOfReceipt()
    stamper.add_message(5)                        # received before any /clock: no sim time
    # a burst: both subscriptions' callbacks run late; the messages' callback runs first
    for received_ns in (110, 210, 310):
        stamper.add_message(received_ns)
    assert stamper.resolve() == []                # no /clock processed yet: wait, do not guess
    for received_ns, clock_s in ((100, 1.0), (200, 2.0), (300, 3.0)):
        stamper.add_clock(received_ns, clock_s)
    assert stamper.resolve() == [1.0, 2.0]        # 310 waits: a /clock received before it may still be queued
    stamper.add_clock(400, 4.0)
    stamper.add_message(400)                      # received together with a /clock: that clock
    assert stamper.resolve() == [3.0, 4.0]
    assert len(stamper.clock_receipts_ns) == 1    # superseded clocks are dropped


@pytest.mark.graph
@pytest.mark.timing
def test_hz_is_not_fooled_by_callbacks_run_late(publisher, monkeypatch):
    """A busy hz process (here: 0.3 s before its first spin) gets the backlog in one burst.

    By callback time that compresses the window and reads ~123 Hz for this 100 Hz topic (a CI
    run read 126); by the middleware's reception stamps the rate stays right.
    """
    import io

    from ehra_ros.cli import topic_tools

    spin_for = topic_tools._Session.spin_for
    delayed = []

    def busy_then_spin(self, seconds, until=lambda: False):
        if not delayed and any(True for _ in self.node.subscriptions):   # subscribed, not spun yet
            delayed.append(True)
            time.sleep(0.3)
        return spin_for(self, seconds, until)

    monkeypatch.setattr(topic_tools._Session, 'spin_for', busy_then_spin)
    out = io.StringIO()
    stats = topic_tools.topic_hz('/ehra/test/array', duration_s=1.6, out=out)
    assert delayed, 'the busy spell did not happen'
    assert stats is not None, out.getvalue()
    assert_wall_rate(stats['rate_hz'], out.getvalue())


def test_sim_time_of_receipt_is_bounded_when_clock_stops():
    from ehra_ros.cli.topic_tools import SimTimeOfReceipt

    stamper = SimTimeOfReceipt()
    stamper.add_clock(0, 0.0)
    for received_ns in range(1, SimTimeOfReceipt.MAX_KEPT + 11):   # the topic goes on, /clock does not
        stamper.add_message(received_ns)
    assert len(stamper.pending_receipts_ns) == SimTimeOfReceipt.MAX_KEPT
    stamper.add_clock(10**9, 1.0)
    assert stamper.resolve() == [0.0] * SimTimeOfReceipt.MAX_KEPT     # sim time stood still for them
