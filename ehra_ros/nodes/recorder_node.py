"""Recorder node: every ``/ehra/**`` topic plus ``/clock`` and ``/diagnostics``
into one rosbag2 bag (MCAP storage, format version 9), written with rosbags.

* Topics are discovered by polling the ROS graph (at start, then every
  ``discovery_period_s`` of wall time) and subscribed with ``raw=True``: the
  serialized CDR bytes go to the bag untouched (no deserialization).
* The subscription QoS follows the publishers (reliable unless one is
  best-effort, transient_local if all are, so latched ``/ehra/run_info`` is
  received even by a late recorder). The bag's ``offered_qos_profiles`` are the
  publishers' profiles with every field DDS discovery does not carry (history,
  depth) or leaves unknown filled in, so the metadata never says ``unknown``.
* Log time (``use_sim_time`` true): the message's **sample time**, read by the stamp
  rule the contract table gives its topic (ehra_ros.ros.contract): ``header.stamp``
  for the sensor_msgs types, the first field of the Float64MultiArray topics, the
  clock of ``/clock``, and for the FDI's headerless flag and f_s_hat the stamp of the
  estimated angle they follow (the k-th of each with the k-th estimate: such a
  message is written once its estimate is in).  So a bag's timeline is the
  simulation's, however late the recorder is.  Messages without a sample time
  (latched run info, topics not in the contract, a stamp that does not decode) get
  the latest ``/clock`` this node processed (0 before the first: run info sorts
  first, as a replay needs it).  With ``use_sim_time`` false: wall time when the
  callback runs (rosbag2 since Jazzy takes the middleware's reception stamp from
  the message info; rclpy 7.1.6's EventsExecutor fails on callbacks that take
  message info, ``SystemError: null argument to internal routine``, so this node
  cannot yet).
* ``stop_after_clock_s`` > 0: once ``/clock`` reaches it, keep recording for
  ``stop_grace_s`` of wall time (the last step's messages) and then finalize
  and exit 0 by itself.
  With ``stop_wait_for_publishers_s`` > 0 it also waits (up to that long) until
  the recorded topics have no publisher left: a node exits only after its reliable
  samples were acknowledged, so a sample DDS had to repair is not cut off.
* On finalize (SIGINT, SIGTERM or the stop above) every subscription is drained
  (messages already in the DDS reader caches are taken and written, so none is
  lost to a missed executor event), then the writer is closed, which writes the
  MCAP summary and ``metadata.yaml``; per-topic counts are logged.
* The bag is written by ehra_ros.offline.bag_writer.BagWriter as rosbag2 (Jazzy) writes
  it: MCAP profile ros2, the type hash per channel, the ``rosbag2`` metadata record
  with ros_distro jazzy, CRCs and ``metadata.yaml`` v9.
* Crash safety: the MCAP writer keeps the current chunk in memory until it
  exceeds 1 MiB, so a SIGKILL would lose up to 1 MiB of messages and the file has
  no summary. Every ``chunk_flush_period_s``
  this node closes the pending chunk and flushes the file, so a killed
  recorder leaves a file readable (by a streaming MCAP reader) up to the last
  flushed chunk. ``metadata.yaml`` only exists after a clean finalize;
  ``ehra bag reindex BAG`` (ehra_ros.offline.bag_tools) rebuilds a complete bag from it.

Run: ``ros2 run ehra_ros recorder --ros-args -p use_sim_time:=true -p run_label:=demo``
or ``python -m ehra_ros.nodes.recorder_node --ros-args -p bag_path:=/tmp/bag``.
"""

from __future__ import annotations

import datetime
import json
import sys
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ehra_ros.ros import cdr, contract, messages
from ehra_ros.offline.bag_analysis import (FOREIGN_COPIES_KEY, FOREIGN_PUBLISHERS_KEY, UNATTRIBUTED_COPIES_KEY,
                                           foreign_copy_topic, unattributed_copy_topic)
from std_msgs.msg import String

from ehra_ros.ros.announcement import identity_fields
from ehra_ros.ros.attribution import LoopTopicAttribution
from ehra_ros.ros.qos import LATCHED_QOS
from ehra_ros.ros.graph_io import endpoint_node_name
from ehra_ros.offline.bag_writer import BagWriter
from ehra_ros.ros.life_cycle import request_shutdown, run_node
from ehra_ros.ros.parameters import ParameterSpec, declare_parameters
from ehra_ros.ros.messages import import_message_class

CLOCK_TOPIC = contract.CLOCK
#: 'after:' topics: messages waiting for their companion's stamp before they are written at
#: the latest clock instead (the companion is missing), and companion stamps kept.
FOLLOWERS_WAITING_MAX = 2000
FOLLOWER_STAMPS_KEPT = 100_000

#: QosTime for an infinite duration, as rosbag2 writes it (2**63 - 1 ns).
_INFINITE_QOS_TIME = QosTime(9223372036, 854775807)
_INFINITE_NS = 2**63 - 1
#: rosgraph_msgs/Clock in CDR: 4-byte encapsulation header, int32 sec, uint32 nanosec.
#: Topics of the loop (one producer each, ehra_ros.ros.contract) and /clock: their publishers are
#: noted at every discovery poll; metadata.yaml custom data keys for them.
LOOP_TOPICS = frozenset(t.name for t in contract.TOPICS if t.producer != '*')
PUBLISHERS_KEY = 'ehra.publishers'
#: Exit status when the bag cannot be written (disk full, I/O error): said on one line.
WRITE_FAILED_EXIT_CODE = 6

PARAMETERS = (
    ParameterSpec('bag_path', '', 'Bag directory to create (must not exist). '
                  'Empty: bags/<YYYYmmdd-HHMMSS>_<run_label> relative to the working directory.'),
    ParameterSpec('run_label', 'run', 'Label used in the default bag directory name and '
                  'stored in the bag custom_data.'),
    ParameterSpec('stop_after_clock_s', 0.0, 'Finalize and exit 0 once /clock reaches this '
                  'time [s]; 0 = record until SIGINT/SIGTERM.', min=0.0),
    ParameterSpec('stop_grace_s', 0.2, 'Wall time [s] to keep recording after '
                  'stop_after_clock_s was reached (messages of the last step).', min=0.0, max=10.0),
    ParameterSpec('stop_wait_for_publishers_s', 0.0, 'After stop_after_clock_s: also wait up to this '
                  'wall time [s] until no recorded topic has a publisher (the graph has exited and '
                  'its samples were acknowledged); 0 = do not wait.', min=0.0, max=600.0),
    ParameterSpec('discovery_period_s', 0.2, 'Wall-time period [s] of the topic discovery poll.',
                  min=0.01, max=10.0),
    ParameterSpec('subscription_depth', 1000, 'Keep-last depth [messages] of every recording '
                  'subscription (large: a briefly busy recorder must not drop).', min=1,
                  max=1_000_000),
    ParameterSpec('external_nodes', [''], 'roles played by a user\'s node (controller, fdi): their '
                  'record-only topics are not waited for before the recorder says it is ready'),
    ParameterSpec('chunk_flush_period_s', 1.0, 'Wall-time period [s] at which the pending MCAP '
                  'chunk is closed and flushed to disk (bounds data lost on SIGKILL); '
                  '0 = only when a chunk exceeds 1 MiB.', min=0.0, max=3600.0),
)


is_recorded_topic = contract.is_recorded


def sample_stamp_reader(topic: str, msgtype: str):
    """``raw -> sample time [ns]`` by the contract's stamp rule for ``topic``, or None when
    its messages carry no sample time of their own (latched, unknown topics or another type
    than the contract's, e.g. a contract-1 bag played back, and the 'after:' topics, which
    the recorder pairs)."""
    entry = contract.BY_NAME.get(topic)
    if entry is None or entry.msgtype != msgtype:
        return None
    if entry.stamp in (contract.STAMP_HEADER, contract.STAMP_CLOCK):
        return cdr.read_stamp_ns
    if entry.stamp == contract.STAMP_FIRST_FIELD:
        return lambda raw: messages.stamp_ns(cdr.decode_float64_array(raw)[1][0])
    return None


def _qos_time(duration) -> QosTime:
    nanoseconds = duration.nanoseconds
    if nanoseconds >= _INFINITE_NS or nanoseconds <= 0:
        return _INFINITE_QOS_TIME  # 0 = "default" = infinite for deadline/lifespan/lease
    seconds, remainder = divmod(nanoseconds, 1_000_000_000)
    return QosTime(int(seconds), int(remainder))


def bag_qos(profile: QoSProfile, depth: int) -> Qos:
    """Publisher QoS (from graph discovery) -> rosbags Qos with no 'unknown' field.

    DDS discovery does not carry history/depth (rmw reports UNKNOWN/0), so the
    profile is stored as keep_last with the recorder's subscription ``depth``.
    """
    reliability = (QosReliability.BEST_EFFORT
                   if profile.reliability == ReliabilityPolicy.BEST_EFFORT
                   else QosReliability.RELIABLE)
    durability = (QosDurability.TRANSIENT_LOCAL
                  if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                  else QosDurability.VOLATILE)
    liveliness = {LivelinessPolicy.MANUAL_BY_TOPIC: QosLiveliness.MANUAL_BY_TOPIC}.get(
        profile.liveliness, QosLiveliness.AUTOMATIC)
    if profile.history == HistoryPolicy.KEEP_ALL:
        history, depth = QosHistory.KEEP_ALL, 0
    else:
        history = QosHistory.KEEP_LAST
        depth = profile.depth if profile.depth > 0 else depth
    return Qos(history=history, depth=depth, reliability=reliability, durability=durability,
               deadline=_qos_time(profile.deadline), lifespan=_qos_time(profile.lifespan),
               liveliness=liveliness,
               liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def subscription_qos(publisher_profiles: List[QoSProfile], depth: int) -> QoSProfile:
    """A subscription QoS compatible with every publisher and as strong as they allow."""
    reliable = all(p.reliability != ReliabilityPolicy.BEST_EFFORT for p in publisher_profiles)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publisher_profiles)
    # Reliable volatile topics are taken keep-all: when the recorder lags, DDS holds the
    # samples back (and the nodes' AckPacer slows the graph) instead of dropping them.
    history = HistoryPolicy.KEEP_ALL if reliable and not latched else HistoryPolicy.KEEP_LAST
    return QoSProfile(
        history=history, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def default_bag_path(run_label: str, now: Optional[datetime.datetime] = None) -> Path:
    stamp = (now or datetime.datetime.now()).strftime('%Y%m%d-%H%M%S')
    return Path('bags') / f'{stamp}_{run_label}'


class Recorder(Node):
    """Records the ehra graph's topics from raw bytes into a rosbag2/MCAP bag."""

    NODE_NAME = 'recorder'

    def __init__(self):
        super().__init__(self.NODE_NAME)
        self.params = declare_parameters(self, PARAMETERS)
        self.use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self.bag_path = (Path(self.params['bag_path']) if self.params['bag_path']
                         else default_bag_path(self.params['run_label']))
        if self.bag_path.exists():
            raise FileExistsError(f'bag directory {self.bag_path} already exists; '
                                  'refusing to overwrite it (choose another bag_path)')

        self.typestore = get_typestore(Stores.ROS2_JAZZY)
        try:
            self.writer = BagWriter(self.bag_path)
        except OSError as error:  # disk full, read-only: one line, exit 2 (run_node)
            raise ValueError(f'cannot create the bag {self.bag_path}: {error.strerror or error}') from None
        self.write_error: Optional[OSError] = None   # the first failed write (disk full): recording stopped
        self.lost_after_write_error = 0
        self.writer.set_custom_data('ehra.run_label', self.params['run_label'])
        self.writer.set_custom_data('ehra.contract_version', str(contract.CONTRACT_VERSION))
        self._finalized = False

        self.message_counts: Dict[str, int] = {}
        # Not "_subscriptions": that name belongs to rclpy.node.Node.
        self._recording_subscriptions: Dict[str, object] = {}
        self._connections: Dict[str, object] = {}  # topic -> rosbags Connection
        self._skipped_topics: Dict[str, str] = {}  # topic -> reason (logged once)
        self._latest_clock_ns = 0
        self.unstamped: Dict[str, int] = {}   # step messages whose sample time did not decode
        # 'after:' topics: companion topic -> {dependent topic: OrderedPairing}
        self._followers: Dict[str, Dict[str, messages.OrderedPairing]] = {}
        self._clock_received = False  # sim time 0 is a valid time: track receipt explicitly
        self._stop_clock_ns = int(round(self.params['stop_after_clock_s'] * 1e9))
        self._stop_timer = None
        self.publishers_seen: Dict[str, set] = {}       # loop topic -> every publisher seen on it
        self.foreign_publishers: Dict[str, list] = {}   # loop topic -> its publishers, when it had several
        self._several_publishers: Dict[str, dict] = {}  # loop topic -> {GID: name} seen while it had several
        self._recording_qos: Dict[str, QoSProfile] = {}
        self._channel_specs: Dict[str, tuple] = {}   # topic -> (msgtype, msgdef, rihs01, bag QoS) of its channel
        # loop topic -> the SourcedSubscription that copies its foreign samples (foreign_copy_topic)
        self._attributing: Dict[str, object] = {}
        self.foreign_copies: Dict[str, str] = {}
        # recorded stamped loop topic -> which of its samples can be attributed (ros.attribution);
        # the ones that cannot are copied to unattributed_copy_topic(topic)
        self._attributions: Dict[str, LoopTopicAttribution] = {}
        self.unattributed_copies: Dict[str, str] = {}

        wall_clock = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(self.params['discovery_period_s'], self.discover_topics,
                          clock=wall_clock)
        # The start-up handshake: once every step topic's recording subscription has matched its
        # publisher, say so on /ehra/run_info (the plant steps only then: no first sample lost).
        external = [n for n in self.params['external_nodes'] if n]
        self.ready_topics = [t.name for t in contract.TOPICS if (t.is_step or t.name == CLOCK_TOPIC)
                             and not (t.producer in external and not t.consumers)]
        self.ready_publisher = self.create_publisher(String, contract.RUN_INFO, LATCHED_QOS)
        self.ready_timer = self.create_timer(0.02, self.announce_when_ready, clock=wall_clock)
        if self.params['chunk_flush_period_s'] > 0:
            if self.writer.can_flush_chunks:
                self.create_timer(self.params['chunk_flush_period_s'], self.flush_chunk,
                                  clock=wall_clock)
            else:
                self.get_logger().warning(self.writer.flush_warning)
        self.get_logger().info(f'recording into {self.bag_path} '
                               f"(use_sim_time={self.use_sim_time}, "
                               f"stop_after_clock_s={self.params['stop_after_clock_s']})")
        self.discover_topics()

    def announce_when_ready(self) -> None:
        """The recorder's announcement (``node`` 'recorder', with the identity fields of
        ros.announcement) once each of ``ready_topics`` has a matched publisher."""
        if any(topic not in self._recording_subscriptions
               or self._recording_subscriptions[topic].get_publisher_count() < 1 for topic in self.ready_topics):
            return
        self.ready_timer.cancel()
        info = {'node': contract.RECORDER, 'name': contract.RECORDER, 'contract_version': contract.CONTRACT_VERSION,
                'recording': str(self.bag_path), **identity_fields(contract.RECORDER)}
        self.ready_publisher.publish(String(data=json.dumps(info)))
        self.get_logger().info(f'matched every step topic ({len(self.ready_topics)}): ready')

    # ----------------------------------------------------------------- discovery
    def discover_topics(self) -> None:
        """Subscribe to every recorded topic that has a publisher and no subscription yet, and
        note every publisher seen on the loop topics (foreign ones are marked in the bag)."""
        for topic, types in self.get_topic_names_and_types():
            if topic not in self._recording_subscriptions and is_recorded_topic(topic):
                self._discovered(topic, types)
            if topic in LOOP_TOPICS:   # after subscribing: the first poll of a topic counts too
                self._note_publishers(topic)

    def _discovered(self, topic: str, types: List[str]) -> None:
        publishers = self.get_publishers_info_by_topic(topic)
        if not publishers:
            return  # only subscribers so far: wait for a publisher (and its QoS)
        msgtype = types[0]
        if len(types) > 1:
            self._skip_once(topic, f'has several types {types}; recording {msgtype} only')
        try:
            self._subscribe(topic, msgtype, publishers)
        except Exception as error:  # noqa: BLE001 - unknown type etc.: keep recording the rest
            self._skip_once(topic, f'cannot be recorded: {error}')

    def _note_publishers(self, topic: str) -> None:
        """Remember the publishers of a loop topic; two or more at once (the contract has one
        producer per topic) are foreign, said once in the log and kept for metadata.yaml.
        Publishers are told apart by GID, not name: a second node named /controller is foreign
        too (listed twice by name)."""
        infos = self.get_publishers_info_by_topic(topic)
        names = {bytes(info.endpoint_gid): endpoint_node_name(info)
                 for info in infos if info.node_name != '_NODE_NAME_UNKNOWN_'}   # not named yet: next poll
        gids = [bytes(info.endpoint_gid) for info in infos]   # named or not
        self.publishers_seen.setdefault(topic, set()).update(names.values())
        attribution = self._attributions.get(topic)
        if attribution is not None and attribution.on_poll(gids):
            self._attribute_foreign_samples(topic, infos, attribution)
        if len(names) < 2:
            return
        several = self._several_publishers.setdefault(topic, {})
        if not several:
            self.get_logger().warning(f'{topic} has {len(names)} publishers ({", ".join(sorted(names.values()))}): the '
                                      'contract has one; recording all of them, marked in the bag metadata')
        several.update(names)
        self.foreign_publishers[topic] = sorted(several.values())

    def _attribute_foreign_samples(self, topic: str, infos, attribution: LoopTopicAttribution) -> None:
        """From now on copy each sample of ``topic`` that a publisher other than the graph's own
        sent (per-sample GID) to foreign_copy_topic(topic), so the analysis can leave those out;
        the topic itself keeps recording every sample.  The own publisher: the one named as the
        contract's producer, else the one whose node announced itself, else the topic's only
        publisher before the others came (LoopTopicAttribution.own_publisher).  Not possible
        when none tells it, or the rcl libraries for per-sample GIDs cannot be loaded: the
        topic's samples stay unattributed."""
        from ehra_ros.ros.publisher_identity import AVAILABLE, make_sourced_subscription

        entry = contract.BY_NAME.get(topic)
        announced = {endpoint_node_name(i) for i in self.get_publishers_info_by_topic(contract.RUN_INFO)}
        own_gid = attribution.own_publisher([(bytes(i.endpoint_gid), endpoint_node_name(i)) for i in infos],
                                            f'/{entry.producer}' if entry is not None else '', announced)
        if own_gid is None or not AVAILABLE:
            why = ("the graph's own publisher cannot be told apart" if own_gid is None
                   else 'no per-sample publisher GID here (the rcl libraries did not load)')
            self.get_logger().warning(f'{topic}: its samples cannot be attributed from now on ({why}): copied to '
                                      f'{unattributed_copy_topic(topic)}')
            return
        msgtype = self._channel_specs[topic][0]
        copy_topic = foreign_copy_topic(topic)
        copy = self._copy_connection(topic, copy_topic)
        self.foreign_copies[topic] = copy_topic
        write = self._guarded_write()
        log_time = self._log_time(topic, msgtype)   # the original topic's stamp rule: the same log time

        def on_sample(raw: bytes, gid: bytes) -> None:
            if gid == own_gid:
                return
            write(copy, log_time(raw), raw)
            self.message_counts[copy_topic] += 1
            attribution.on_foreign_copy(raw)
        self._attributing[topic] = make_sourced_subscription(
            self, import_message_class(msgtype), topic, self._recording_qos[topic], on_sample)
        own_name = next((endpoint_node_name(i) for i in infos if bytes(i.endpoint_gid) == own_gid), '?')
        self.get_logger().warning(f'{topic}: copying the samples of its foreign publisher(s) to {copy_topic} '
                                  f'(by publisher GID; the own one is {own_name}); the samples until that works '
                                  f'cannot be attributed: copied to {unattributed_copy_topic(topic)}')

    def _copy_connection(self, topic: str, copy_topic: str):
        """The channel beside ``topic`` for copies of some of its samples (its type and QoS)."""
        copy = self._connections.get(copy_topic)
        if copy is None:
            copy = self.writer.add_connection(copy_topic, *self._channel_specs[topic], serialization_format='cdr')
            self._connections[copy_topic] = copy
            self.message_counts[copy_topic] = 0
        return copy

    def _unattributed_marker(self, topic: str):
        """``(log time, raw) -> None`` copying a sample of ``topic`` that cannot be attributed to
        unattributed_copy_topic(topic) (its channel made at the first)."""
        write = self._guarded_write()
        copy_topic = unattributed_copy_topic(topic)

        def mark(log_time_ns: int, raw: bytes) -> None:
            copy = self._copy_connection(topic, copy_topic)
            self.unattributed_copies[topic] = copy_topic
            write(copy, log_time_ns, raw)
            self.message_counts[copy_topic] += 1
        return mark

    def _skip_once(self, topic: str, reason: str) -> None:
        if self._skipped_topics.get(topic) != reason:
            self._skipped_topics[topic] = reason
            self.get_logger().warning(f'topic {topic} {reason}')

    def _subscribe(self, topic: str, msgtype: str, publishers) -> None:
        depth = self.params['subscription_depth']
        profiles = [info.qos_profile for info in publishers]
        msgdef, rihs01 = self._message_definition(msgtype)
        advertised_hash = str(getattr(publishers[0], 'topic_type_hash', '') or '')
        if advertised_hash.startswith('RIHS01_') and advertised_hash != rihs01:
            self.get_logger().warning(f'{topic}: type hash of {msgtype} in the graph '
                                      f'({advertised_hash}) differs from the recorded '
                                      f'definition ({rihs01})')
        channel = self._connections.get(topic)
        if channel is None:  # (kept if create_subscription below failed: retry reuses it)
            self._channel_specs[topic] = (msgtype, msgdef, rihs01, [bag_qos(profile, depth) for profile in profiles])
            channel = self.writer.add_connection(topic, *self._channel_specs[topic], serialization_format='cdr')
            self._connections[topic] = channel
            self.message_counts[topic] = 0
        qos = self._recording_qos[topic] = subscription_qos(profiles, depth)
        entry = contract.BY_NAME.get(topic)
        if topic in LOOP_TOPICS and topic != CLOCK_TOPIC and entry is not None and entry.stamped_after is None:
            # ('after:' topics are paired by order, not told apart by their bytes: not attributed)
            self._attributions[topic] = LoopTopicAttribution(self._unattributed_marker(topic))
        callback = (self._make_clock_callback(channel) if topic == CLOCK_TOPIC
                    else self._make_callback(topic, msgtype, channel))
        self._recording_subscriptions[topic] = self.create_subscription(
            import_message_class(msgtype), topic, callback, qos, raw=True)
        self.get_logger().info(
            f'recording {topic} [{msgtype}] ({qos.reliability.name.lower()}, '
            f'{qos.durability.name.lower()}, {len(publishers)} publisher(s))')

    def _message_definition(self, msgtype: str):
        """(msgdef text in ros2msg form incl. dependencies, RIHS01 hash) of ``msgtype``."""
        if msgtype not in self.typestore.fielddefs:
            self._register_from_share(msgtype)
        msgdef, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
        return msgdef, self.typestore.hash_rihs01(msgtype)

    def _register_from_share(self, msgtype: str) -> None:
        """Teach the typestore a type it lacks from ``share/<pkg>/msg/<Name>.msg``."""
        from ament_index_python.packages import get_package_share_directory
        pending, seen = [msgtype], set()
        while pending:
            name = pending.pop()
            if name in seen or name in self.typestore.fielddefs:
                continue
            seen.add(name)
            package, interface, short = name.split('/')
            path = Path(get_package_share_directory(package)) / interface / f'{short}.msg'
            types = get_types_from_msg(path.read_text(encoding='utf-8'), name)
            self.typestore.register(types)
            for _, fields in types.values():
                for _, field_type in fields:
                    pending.extend(_referenced_types(field_type))

    # ----------------------------------------------------------------- callbacks
    def _timestamp_ns(self) -> int:
        # Under sim time, messages before the first /clock (latched run info) belong to the
        # start of the run: stamp them 0 so they sort first, as a replay needs them.
        if self.use_sim_time:
            return self._latest_clock_ns if self._clock_received else 0
        return time.time_ns()

    def _guarded_write(self):
        """writer.write that turns a failed write (ENOSPC, EIO) into one error line and a stop
        with WRITE_FAILED_EXIT_CODE instead of an exception in the executor; messages after it
        are counted as lost."""
        write = self.writer.write

        def guarded(connection, stamp: int, raw) -> None:
            if self.write_error is not None:
                self.lost_after_write_error += 1
                return
            try:
                write(connection, stamp, raw)
            except OSError as error:
                self._on_write_error(error)
        return guarded

    def _on_write_error(self, error: OSError) -> None:
        if self.write_error is not None:
            return
        self.write_error = error
        self.get_logger().error(f'cannot write the bag {self.bag_path}: {error.strerror or error}; recording '
                                f'stopped (what was flushed before stays readable: `ehra bag reindex '
                                f'{self.bag_path}` once there is space)')
        request_shutdown(self, WRITE_FAILED_EXIT_CODE)

    def _log_time(self, topic: str, msgtype: str) -> Callable[[bytes], int]:
        """``raw -> log time [ns]`` of a message of ``topic``: its sample time where it carries one
        under sim time (one that does not decode: the latest /clock, counted in ``unstamped``),
        else the time of receipt."""
        receipt_stamp = self._timestamp_ns
        read_stamp = sample_stamp_reader(topic, msgtype) if self.use_sim_time else None
        if read_stamp is None:
            return lambda raw: receipt_stamp()

        def sample_stamp(raw: bytes) -> int:
            try:
                return read_stamp(raw)
            except (cdr.CdrError, IndexError):
                self.unstamped[topic] = self.unstamped.get(topic, 0) + 1
                return receipt_stamp()
        return sample_stamp

    def _make_callback(self, topic: str, msgtype: str, connection) -> Callable[[bytes], None]:
        write = self._guarded_write()
        counts = self.message_counts
        receipt_stamp = self._timestamp_ns
        entry = contract.BY_NAME.get(topic)
        log_time = self._log_time(topic, msgtype)
        leader = (entry.stamped_after if (entry is not None and entry.msgtype == msgtype
                                          and self.use_sim_time) else None)
        followers = self._followers.setdefault(topic, {})

        if leader is not None:
            pairing = self._followers.setdefault(leader, {}).setdefault(
                topic, messages.OrderedPairing(max_pending=FOLLOWER_STAMPS_KEPT))

            def on_follower(raw: bytes) -> None:
                for stamp, _, pending in pairing.add_value(bytes(raw)):
                    write(connection, stamp, pending)
                while len(pairing.values) > FOLLOWERS_WAITING_MAX:  # the companion is not coming
                    self.unstamped[topic] = self.unstamped.get(topic, 0) + 1
                    write(connection, receipt_stamp(), pairing.values.popleft())
                counts[topic] += 1
            return on_follower

        attribution = self._attributions.get(topic)
        attribute = attribution.on_sample if attribution is not None else None

        def on_message(raw: bytes) -> None:
            stamp = log_time(raw)
            write(connection, stamp, raw)
            counts[topic] += 1
            if attribute is not None:
                attribute(stamp, raw)
            for follower, pairing in followers.items():
                for paired_stamp, _, pending in pairing.add_stamp(stamp):
                    write(self._connections[follower], paired_stamp, pending)
        return on_message

    def flush_followers(self) -> int:
        """Write the 'after:' messages still waiting for their companion (at the latest clock)."""
        flushed = 0
        for followers in self._followers.values():
            for follower, pairing in followers.items():
                while pairing.values:
                    self._guarded_write()(self._connections[follower], self._timestamp_ns(),
                                          pairing.values.popleft())
                    flushed += 1
                pairing.stamps.clear()
        return flushed

    def _make_clock_callback(self, connection) -> Callable[[bytes], None]:
        write = self._guarded_write()
        counts = self.message_counts

        def on_clock(raw: bytes) -> None:
            clock_ns = cdr.leading_stamp_ns(raw)
            self._latest_clock_ns = clock_ns
            if not self._clock_received:  # the run starts: CPU after this is the recording's (`ehra bench`)
                self.ready_cpu_s = time.process_time()
            self._clock_received = True
            write(connection, self._timestamp_ns(), raw)
            counts[CLOCK_TOPIC] += 1
            if self._stop_clock_ns and clock_ns >= self._stop_clock_ns and self._stop_timer is None:
                self._begin_stop()
        return on_clock

    def _begin_stop(self) -> None:
        """Drain, then stop: finalize once no message arrived for ``stop_grace_s`` (wall).

        The final /clock may overtake the last step's messages on other topics, and a
        recorder that lags behind the graph still has queued samples; a quiet period
        rather than a fixed delay makes sure they are all written.
        """
        grace_s = self.params['stop_grace_s']
        self.get_logger().info(f"/clock reached stop_after_clock_s="
                               f"{self.params['stop_after_clock_s']} s; stopping after {grace_s} s "
                               'without messages')
        if grace_s <= 0:
            self._stop_timer = True
            request_shutdown(self, 0)
            return
        wall = time.monotonic
        state = {'count': -1, 'since': wall()}
        publisher_wait_s = self.params['stop_wait_for_publishers_s']
        give_up_at = wall() + publisher_wait_s

        def publishers_left() -> list:
            # (its own readiness announcement on /ehra/run_info is no publisher to wait for)
            return [topic for topic in self._connections
                    if self.count_publishers(topic) > (1 if topic == contract.RUN_INFO else 0)]

        def stop_when_quiet() -> None:
            total = sum(self.message_counts.values())
            if total != state['count']:
                state['count'], state['since'] = total, wall()
            elif wall() - state['since'] >= grace_s:
                if publisher_wait_s > 0:
                    left = publishers_left()
                    if left and wall() < give_up_at:
                        return
                    if left:
                        self.get_logger().warning(
                            f'stopping although {len(left)} recorded topic(s) still have publishers '
                            f'after {publisher_wait_s} s: {", ".join(sorted(left))}')
                self._stop_timer.cancel()
                request_shutdown(self, 0)
        self._stop_timer = self.create_timer(min(0.05, grace_s / 4), stop_when_quiet,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))

    def flush_chunk(self) -> None:
        """Close the pending MCAP chunk (if it holds messages) and flush the file."""
        if not self._finalized and self.write_error is None:
            try:
                self.writer.flush_chunk()
            except OSError as error:
                self._on_write_error(error)

    # ------------------------------------------------------------------ shutdown
    def drain_subscriptions(self) -> int:
        """Take and write every message still waiting in a recording subscription."""
        drained = 0
        for topic, subscription in list(self._recording_subscriptions.items()):
            callback = subscription.callback
            for _ in range(1_000_000):
                try:
                    # rclpy has no public take(): the executor's own call on the subscription's
                    # (public) handle, so the last messages are written before the bag closes.
                    with subscription.handle:
                        taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
                except Exception as error:  # noqa: BLE001 - context gone: nothing more to take
                    self.get_logger().warning(f'{topic}: cannot drain: {error}')
                    break
                if taken is None:
                    break
                callback(taken[0])
                drained += 1
        for attributing in self._attributing.values():   # the foreign samples still waiting
            attributing.take_data()
        return drained

    def finalize(self) -> None:
        """Close the bag (MCAP summary + metadata.yaml) and log the counts. Idempotent."""
        if self._finalized:
            return
        self._finalized = True
        drained = self.drain_subscriptions()
        if drained:
            self.get_logger().info(f'drained {drained} message(s) still queued in the subscriptions')
        unpaired = self.flush_followers()
        if unpaired:
            self.get_logger().warning(f'{unpaired} headerless message(s) had no companion stamp: '
                                      'logged at the latest /clock')
        if self.unstamped:
            self.get_logger().warning(f'messages whose sample time did not decode (logged at the latest /clock): '
                                      f'{self.unstamped}')
        for subscription in self._recording_subscriptions.values():
            self.destroy_subscription(subscription)
        self._recording_subscriptions.clear()
        for attributing in self._attributing.values():
            attributing.destroy()
        self._attributing.clear()
        if self.write_error is None:
            self.writer.set_custom_data('ehra.message_counts', json.dumps(self.message_counts))
            self.writer.set_custom_data(PUBLISHERS_KEY, json.dumps({t: sorted(n) for t, n in self.publishers_seen.items()}))
            if self.foreign_publishers:
                self.writer.set_custom_data(FOREIGN_PUBLISHERS_KEY, json.dumps(self.foreign_publishers))
            if self.foreign_copies:
                self.writer.set_custom_data(FOREIGN_COPIES_KEY, json.dumps(self.foreign_copies))
            if self.unattributed_copies:
                self.writer.set_custom_data(UNATTRIBUTED_COPIES_KEY, json.dumps(self.unattributed_copies))
            try:
                self.writer.close()
            except OSError as error:
                self._on_write_error(error)
        if self.write_error is not None:
            self.get_logger().error(f'bag {self.bag_path} NOT closed: {self.write_error.strerror or self.write_error} '
                                    f'({self.lost_after_write_error} message(s) after the failed write were not '
                                    f'written); free space, then `ehra bag reindex {self.bag_path}`')
            return
        total = sum(self.message_counts.values())
        lines = '\n'.join(f'  {topic}: {count}' for topic, count in sorted(
            self.message_counts.items()))
        self.get_logger().info(f'closed {self.bag_path}: {total} messages\n{lines}')


def _referenced_types(field_type) -> List[str]:
    """Message type names a rosbags field type refers to (recursing into sequences)."""
    kind, detail = field_type
    if getattr(kind, 'name', '') == 'NAME':
        return [detail]
    if isinstance(detail, tuple) and detail and isinstance(detail[0], tuple):
        return _referenced_types(detail[0])
    return []


def main(args=None) -> int:
    return run_node(Recorder, args)


if __name__ == '__main__':
    sys.exit(main())
