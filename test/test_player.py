"""The player: replay timing at rate 1 and 2, recorded order, topic selection and remapping,
and a fresh fdi fed from a recorded run reproducing the recorded flag and estimate."""
from __future__ import annotations

import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytestmark = [pytest.mark.ros]

from ehra_ros.offline import bag_analysis
from ehra_ros.ros import contract  # noqa: E402
from ehra_ros.offline.bag_analysis import read_bag  # noqa: E402
from ehra_ros.offline.playback import PlaybackError, parse_remaps, wall_offset_s  # noqa: E402

import synthetic_bags  # noqa: E402

PERIOD_S, COUNT = 0.01, 101   # the timing bag: 1.0 s of messages every 10 ms


@pytest.fixture(scope='module')
def timing_bag(tmp_path_factory):
    return synthetic_bags.write_timing_bag(tmp_path_factory.mktemp('timing') / 'timing', PERIOD_S, COUNT)


class Listener:
    """Subscribes in this process (own rclpy context) and keeps (send time, value) per topic.

    Send time [s] is the source timestamp DDS took when the player wrote the message: the
    player's pacing, unaffected by when this process gets to run its callbacks.
    """

    def __init__(self, float_topics):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64, String

        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('player_test_listener', context=self.context)
        self.received = {}
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for topic in float_topics:
            self.node.create_subscription(Float64, topic, self._keep(topic, lambda m: m.data), reliable)
        self.node.create_subscription(Clock, contract.CLOCK, self._keep(
            contract.CLOCK, lambda m: m.clock.sec + m.clock.nanosec * 1e-9), reliable)
        self.node.create_subscription(String, contract.RUN_INFO, self._keep(contract.RUN_INFO, lambda m: m.data),
                                      QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                                 durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.running = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _keep(self, topic, value_of):
        def callback(message, info):
            self.received.setdefault(topic, []).append((info['source_timestamp'] * 1e-9, value_of(message)))
        return callback

    def _spin(self):
        while self.running:
            self.executor.spin_once(timeout_sec=0.02)

    def values(self, topic):
        return [v for _, v in self.received.get(topic, [])]

    def span_s(self, topic):
        stamps = [t for t, _ in self.received[topic]]
        return stamps[-1] - stamps[0]

    def close(self, expected_counts=None, timeout_s=10.0):
        """Stop once ``expected_counts`` ({topic: n}) arrived (or timeout_s), plus 0.2 s for strays."""
        deadline = time.monotonic() + timeout_s
        while expected_counts and time.monotonic() < deadline and any(
                len(self.received.get(topic, [])) < count for topic, count in expected_counts.items()):
            time.sleep(0.02)
        time.sleep(0.2)
        self.running = False
        self.thread.join()
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def play(bag, *parameters, timeout_s=60):
    command = [sys.executable, '-m', 'ehra_ros.nodes.player_node', '--ros-args', '-p', f'bag_path:={bag}',
               '-p', 'min_subscribers:=1', '-p', 'wait_strict:=true', '-p', 'wait_for_subscribers_s:=20.0']
    for parameter in parameters:
        command += ['-p', parameter]
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout_s)


@pytest.mark.graph
@pytest.mark.timing
@pytest.mark.parametrize('rate', [1.0, 2.0])
def test_replay_timing_and_order(ros_domain_id, timing_bag, rate):
    listener = Listener(['/ehra/test/a', '/ehra/test/c'])
    try:
        result = play(timing_bag, f'rate:={rate}')
    finally:
        listener.close({'/ehra/test/a': COUNT, '/ehra/test/c': COUNT, contract.CLOCK: COUNT})
    assert result.returncode == 0, result.stderr[-2000:]
    assert listener.values('/ehra/test/a') == [float(k) for k in range(COUNT)]      # all, in recorded order
    assert listener.values('/ehra/test/c') == [-float(k) for k in range(COUNT)]
    assert listener.values(contract.CLOCK) == pytest.approx([k * PERIOD_S for k in range(COUNT)])  # recorded /clock
    assert len(listener.values(contract.RUN_INFO)) == 1
    # The pace: the wall time of arrival against the recorded time is a line of slope 1 / rate
    # (a fit over all 101 messages: a few ms of delivery jitter move it by well under 1 %), the
    # whole span and the typical gap as well.
    arrived = np.array([t for t, _ in listener.received['/ehra/test/a']])
    slope = np.polyfit(np.arange(COUNT) * PERIOD_S, arrived, 1)[0]
    print(f'rate {rate}: slope {slope:.4f} (expected {1 / rate:.4f}), span {listener.span_s("/ehra/test/a"):.4f} s')
    assert slope == pytest.approx(1 / rate, rel=0.02)
    expected_s = (COUNT - 1) * PERIOD_S / rate
    assert listener.span_s('/ehra/test/a') == pytest.approx(expected_s, rel=0.05)
    assert np.median(np.diff(arrived)) == pytest.approx(PERIOD_S / rate, rel=0.1)


@pytest.mark.graph
def test_topic_selection_and_remapping(ros_domain_id, timing_bag):
    listener = Listener(['/ehra/test/a', '/ehra/test/b', '/ehra/test/c'])
    try:
        result = play(timing_bag, 'rate:=4.0', "topics:=['/ehra/test/c','/clock']",
                      "remap:=['/ehra/test/c:=/ehra/test/b']")
    finally:
        listener.close({'/ehra/test/b': COUNT, contract.CLOCK: COUNT})
    assert result.returncode == 0, result.stderr[-2000:]
    assert listener.values('/ehra/test/b') == [-float(k) for k in range(COUNT)]
    assert listener.values('/ehra/test/a') == [] and listener.values('/ehra/test/c') == []
    assert listener.values(contract.RUN_INFO) == []
    assert len(listener.values(contract.CLOCK)) == COUNT


@pytest.mark.graph
def test_player_rejects_topics_not_in_the_bag(ros_domain_id, timing_bag):
    result = play(timing_bag, "topics:=['/no/such/topic']", timeout_s=30)
    assert result.returncode == 2 and '/no/such/topic' in result.stderr


def test_playback_helpers():
    assert parse_remaps(['/a:=/b', '/c:=/d/e']) == {'/a': '/b', '/c': '/d/e'}
    with pytest.raises(PlaybackError):
        parse_remaps(['/a=/b'])
    assert wall_offset_s(3_000_000_000, 1_000_000_000, 2.0) == pytest.approx(1.0)


@pytest.mark.graph
def test_fdi_replay_reproduces_the_recorded_flag_and_estimate(case1_abtsmc_graph_bag, tmp_path, capsys):
    """Recorded measured sensors -> fresh fdi with the recorded parameters -> new bag: identical outputs."""
    from ehra_ros.cli.main import main as ehra_main

    out = tmp_path / 'fdi_replay'
    assert ehra_main(['replay-fdi', str(case1_abtsmc_graph_bag), str(out)]) == 0, capsys.readouterr().err
    original, replayed = read_bag(case1_abtsmc_graph_bag), read_bag(out)
    for topic in (bag_analysis.FAULT_FLAG, bag_analysis.FAULT_ESTIMATE, bag_analysis.ESTIMATED_ANGLE, bag_analysis.TRUTH):
        assert np.array_equal(replayed.series[topic], original.series[topic]), topic
    assert replayed.run_info['fdi']['rig']['recording'] is False    # the new fdi, not the recorded one
    assert sorted(replayed.run_info) == ['controller', 'fault_injector', 'fdi', 'plant']
    assert 'detect [s]' in capsys.readouterr().out
