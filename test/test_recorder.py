"""Recorder node end-to-end: a publisher in this process, the recorder as a subprocess."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import rclpy  # noqa: E402 (a required dependency: conftest fails the run if it is missing)

pytestmark = pytest.mark.ros

from rclpy.qos import QoSProfile  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Bool, Float64MultiArray, String  # noqa: E402

from ehra_ros.ros.qos import LATCHED_QOS  # noqa: E402

ARRAY_TOPIC = '/ehra/test/array'
FLAG_TOPIC = '/ehra/test/flag'
RUN_INFO_TOPIC = '/ehra/run_info'
IGNORED_TOPIC = '/not_ehra/ignored'
#: Publisher depth large enough that no reliable sample is overwritten unacked.
PUBLISH_QOS = QoSProfile(depth=200)
STEPS = 20
STOP_AFTER_CLOCK_S = 1.0


class TopicSource:
    """In-process publisher node on its own rclpy context (the test's domain)."""

    def __init__(self, domain_id: int):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('recorder_test_source', context=self.context)
        self.clock = self.node.create_publisher(Clock, '/clock', PUBLISH_QOS)
        self.array = self.node.create_publisher(Float64MultiArray, ARRAY_TOPIC, PUBLISH_QOS)
        self.flag = self.node.create_publisher(Bool, FLAG_TOPIC, PUBLISH_QOS)
        self.run_info = self.node.create_publisher(String, RUN_INFO_TOPIC, LATCHED_QOS)
        self.ignored = self.node.create_publisher(Bool, IGNORED_TOPIC, PUBLISH_QOS)
        # Latched before the recorder exists: it must still get it (transient_local).
        self.run_info.publish(String(data='{"node": "recorder_test_source"}'))

    def wait_for_recorder(self, timeout_s: float = 15.0, sim_time: bool = True) -> None:
        """Until the recorder subscribed to every topic (under sim time /clock also has the
        recorder's TimeSource subscription, which alone does not mean /clock is recorded)."""
        expected = ((self.array, 1), (self.flag, 1), (self.run_info, 1), (self.clock, 2 if sim_time else 1))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(pub.get_subscription_count() >= n for pub, n in expected):
                time.sleep(0.1)  # let the reliable/transient_local handshake settle
                return
            time.sleep(0.02)
        raise TimeoutError('recorder did not subscribe to all topics')

    def publish_steps(self, steps: int, period_s: float = 0.002) -> list:
        """Publish ``steps`` steps; returns the wall time [ns] just before each array message."""
        array_published_ns = []
        for step in range(steps):
            sim_time_ns = step * 10_000_000  # 10 ms steps
            self.clock.publish(_clock(sim_time_ns))
            array_published_ns.append(time.time_ns())
            self.array.publish(Float64MultiArray(data=[step * 0.01, float(step), -1.5]))
            self.flag.publish(Bool(data=step % 2 == 0))
            self.ignored.publish(Bool(data=True))
            time.sleep(period_s)
        return array_published_ns

    def wait_until_acknowledged(self, timeout_s: float = 20.0) -> None:
        """Until the recorder acknowledged every sample (it is then in its reader cache, which
        finalize drains): a condition, not a sleep, on a loaded machine."""
        from rclpy.duration import Duration

        for publisher in (self.clock, self.array, self.flag):
            assert publisher.wait_for_all_acked(Duration(seconds=timeout_s)), publisher.topic_name

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _clock(nanoseconds: int) -> Clock:
    message = Clock()
    message.clock.sec, message.clock.nanosec = divmod(nanoseconds, 1_000_000_000)
    return message


def start_recorder(bag_path: Path, *parameters: str) -> subprocess.Popen:
    command = [sys.executable, '-m', 'ehra_ros.nodes.recorder_node', '--ros-args',
               '-p', f'bag_path:={bag_path}', '-p', 'use_sim_time:=true',
               '-p', 'discovery_period_s:=0.05']
    for parameter in parameters:
        command += ['-p', parameter]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ))


def stop_with_sigterm(recorder: subprocess.Popen) -> str:
    """SIGTERM the recorder (it finalises the bag) and wait up to 10 s for it; its stderr."""
    recorder.send_signal(signal.SIGTERM)
    return recorder.communicate(timeout=10)[1]


def kill_if_running(recorder: subprocess.Popen) -> None:
    if recorder.poll() is None:
        recorder.kill()
        recorder.wait()


@pytest.fixture
def source(ros_domain_id):
    topic_source = TopicSource(ros_domain_id)
    yield topic_source
    topic_source.close()


def read_with_rosbags(bag_path: Path) -> dict:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    messages = {}
    with Reader(bag_path) as reader:
        for connection, timestamp, raw in reader.messages():
            decoded = typestore.deserialize_cdr(raw, connection.msgtype)
            messages.setdefault(connection.topic, []).append((timestamp, decoded))
    return messages


@pytest.mark.graph
def test_records_counts_qos_and_decodes(source, tmp_path):
    bag_path = tmp_path / 'bag'
    recorder = start_recorder(bag_path, f'stop_after_clock_s:={STOP_AFTER_CLOCK_S}',
                              'stop_grace_s:=0.3')
    try:
        source.wait_for_recorder()
        source.publish_steps(STEPS)
        source.clock.publish(_clock(int(STOP_AFTER_CLOCK_S * 1e9)))  # -> recorder stops itself
        _, stderr = recorder.communicate(timeout=15)
    finally:
        kill_if_running(recorder)
    assert recorder.returncode == 0, stderr

    metadata_text = (bag_path / 'metadata.yaml').read_text()
    assert 'unknown' not in metadata_text.lower()
    assert 'storage_identifier: mcap' in metadata_text

    messages = read_with_rosbags(bag_path)
    assert len(messages['/clock']) == STEPS + 1
    assert len(messages[ARRAY_TOPIC]) == STEPS
    assert len(messages[FLAG_TOPIC]) == STEPS
    assert len(messages[RUN_INFO_TOPIC]) == 1
    assert IGNORED_TOPIC not in messages
    assert messages[RUN_INFO_TOPIC][0][1].data == '{"node": "recorder_test_source"}'
    assert [m.data[1] for _, m in messages[ARRAY_TOPIC]] == [float(s) for s in range(STEPS)]
    # Stamps of step messages are sim time (latest /clock), never below the step's clock.
    array_stamps = [stamp for stamp, _ in messages[ARRAY_TOPIC]]
    # Each array message follows its step's /clock from the same source, and the events executor
    # takes them in arrival order: exactly that step's sim time (not 0, not wall-clock epoch ns).
    assert array_stamps == [step * 10_000_000 for step in range(STEPS)]

    from rosbags.rosbag2 import Reader
    with Reader(bag_path) as reader:
        qos_by_topic = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    run_info_qos = qos_by_topic[RUN_INFO_TOPIC][0]
    assert run_info_qos.durability.name == 'TRANSIENT_LOCAL'
    assert run_info_qos.reliability.name == 'RELIABLE'
    assert qos_by_topic[ARRAY_TOPIC][0].history.name == 'KEEP_LAST'

    # The independent mcap + mcap_ros2 reader decodes the same file.
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    mcap_file = next(bag_path.glob('*.mcap'))
    independent_counts = {}
    with open(mcap_file, 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        assert reader.get_summary() is not None
        for _, channel, _, decoded in reader.iter_decoded_messages():
            independent_counts[channel.topic] = independent_counts.get(channel.topic, 0) + 1
            if channel.topic == FLAG_TOPIC:
                assert isinstance(decoded.data, bool)
    assert independent_counts == {topic: len(items) for topic, items in messages.items()}


@pytest.mark.graph
def test_sigterm_finalizes_bag(source, tmp_path):
    bag_path = tmp_path / 'bag'
    recorder = start_recorder(bag_path)
    try:
        source.wait_for_recorder()
        source.publish_steps(5)
        source.wait_until_acknowledged()
        stderr = stop_with_sigterm(recorder)
    finally:
        kill_if_running(recorder)
    assert recorder.returncode == 0, stderr
    assert (bag_path / 'metadata.yaml').exists()
    from mcap.reader import make_reader
    with open(next(bag_path.glob('*.mcap')), 'rb') as handle:
        summary = make_reader(handle).get_summary()
    assert summary is not None and summary.statistics.message_count >= 5 * 3 + 1
    assert len(read_with_rosbags(bag_path)[ARRAY_TOPIC]) == 5


@pytest.mark.graph
@pytest.mark.timing   # a stamp within 2 s of wall time of its publication
def test_wall_time_stamps_without_sim_time(source, tmp_path):
    """Without sim time a message is stamped with the wall time [ns] it was taken at."""
    bag_path = tmp_path / 'bag'
    recorder = start_recorder(bag_path, 'use_sim_time:=false')
    try:
        source.wait_for_recorder(sim_time=False)
        published_ns = source.publish_steps(10, period_s=0.02)
        source.wait_until_acknowledged()
        stderr = stop_with_sigterm(recorder)
    finally:
        kill_if_running(recorder)
    assert recorder.returncode == 0, stderr
    stamps = [stamp for stamp, _ in read_with_rosbags(bag_path)[ARRAY_TOPIC]]
    assert len(stamps) == 10 and stamps == sorted(stamps)
    # taken after it was published, and not long after (a loaded machine: seconds at most)
    assert all(sent <= stamp <= sent + 2_000_000_000 for sent, stamp in zip(published_ns, stamps))


def _flushed_messages(mcap_path) -> int:
    """Messages a streaming MCAP reader gets from a file that may end mid-record."""
    from mcap.exceptions import McapError
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    recovered = 0
    with open(mcap_path, 'rb') as handle:
        try:
            for record in StreamReader(handle, skip_magic=False).records:
                recovered += isinstance(record, Message)
        except (McapError, EOFError):
            pass  # truncated after the last complete record: expected
    return recovered


@pytest.mark.graph
def test_sigkill_leaves_flushed_chunks_readable(source, tmp_path):
    bag_path = tmp_path / 'bag'
    recorder = start_recorder(bag_path, 'chunk_flush_period_s:=0.1')
    try:
        source.wait_for_recorder()
        source.publish_steps(5)
        # wait for the periodic flush (a condition, not a sleep: the machine may be loaded)
        deadline = time.monotonic() + 20.0
        while _flushed_messages(next(bag_path.glob('*.mcap'))) < 5 * 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        recorder.kill()
        recorder.communicate(timeout=10)
    finally:
        kill_if_running(recorder)
    assert not (bag_path / 'metadata.yaml').exists()
    assert _flushed_messages(next(bag_path.glob('*.mcap'))) >= 5 * 3


@pytest.mark.graph
def test_refuses_existing_bag_directory(ros_domain_id, tmp_path):
    bag_path = tmp_path / 'existing'
    bag_path.mkdir()
    (bag_path / 'keep.txt').write_text('do not overwrite')
    recorder = start_recorder(bag_path)
    _, stderr = recorder.communicate(timeout=15)
    assert recorder.returncode == 2
    assert 'recorder: error:' in stderr and 'already exists' in stderr
    assert (bag_path / 'keep.txt').read_text() == 'do not overwrite'
    assert sorted(p.name for p in bag_path.iterdir()) == ['keep.txt']


@pytest.mark.graph
def test_out_of_range_parameter_is_a_clear_error(ros_domain_id, tmp_path):
    recorder = start_recorder(tmp_path / 'bag', 'discovery_period_s:=100.0')
    _, stderr = recorder.communicate(timeout=15)
    assert recorder.returncode == 2
    error_lines = [line for line in stderr.splitlines() if 'error:' in line]
    assert len(error_lines) == 1, stderr
    assert "recorder: error: node 'recorder': parameter 'discovery_period_s' = 100.0" in stderr
    assert '[0.01, 10.0]' in stderr
    assert not (tmp_path / 'bag').exists()


def test_a_second_publisher_with_our_nodes_name_is_marked_foreign():
    """Publishers are told apart by GID: a second node named /controller on /ehra/valve_command
    is marked in the bag like a /rogue (by name alone the two were one, and nothing was marked)."""
    from types import SimpleNamespace

    from ehra_ros.nodes.recorder_node import Recorder
    from ehra_ros.ros import contract

    warnings = []

    def recorder_seeing(*names):
        endpoints = [SimpleNamespace(node_namespace='/', node_name=name, endpoint_gid=bytes([index + 1] * 16))
                     for index, name in enumerate(names)]
        return SimpleNamespace(publishers_seen={}, foreign_publishers={}, _several_publishers={}, _attributing={},
                               _recording_subscriptions={}, _attributions={},
                               get_logger=lambda: SimpleNamespace(warning=warnings.append),
                               get_publishers_info_by_topic=lambda topic: endpoints)

    for names, marked in ((('controller',), {}),
                          (('controller', 'rogue'), {contract.VALVE_COMMAND: ['/controller', '/rogue']}),
                          (('controller', 'controller'), {contract.VALVE_COMMAND: ['/controller', '/controller']})):
        recorder = recorder_seeing(*names)
        Recorder._note_publishers(recorder, contract.VALVE_COMMAND)
        Recorder._note_publishers(recorder, contract.VALVE_COMMAND)   # said once, listed once per publisher
        assert recorder.foreign_publishers == marked, names
    assert len(warnings) == 2 and all('has 2 publishers' in w for w in warnings)
