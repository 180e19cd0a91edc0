"""player node: republishes a recorded bag (rosbag2, MCAP or sqlite3) as if the run were live.

Messages are published raw (the recorded CDR bytes, no deserialisation) in recorded order,
paced by wall time: message i goes out at  start + (stamp_i - stamp_first) / rate.  Our
bags are stamped with sim time at receipt, so rate 1 replays the run in sim time; the
bag's own /clock messages are republished at their place, so nodes running with
use_sim_time follow the recorded clock.  The player itself runs on wall time.

Parameters
    bag_path (str)                  bag directory (required)
    rate (float, 1.0)               playback speed, > 0 (2.0 = twice as fast)
    topics (str[], [])              recorded topics to play; empty = all
    exclude_topics (str[], [])      recorded topics not to play
    exclude_run_info_of (str[], []) node names whose /ehra/run_info is not replayed (a live
                                    node of that name replaces the recorded one)
    remap (str[], [])               '/from:=/to' publish a recorded topic under another name
    loop (bool, false)              start over at the end (the clock jumps back)
    min_subscribers (int, 0)        before starting, wait until every played topic has this
                                    many subscribers ...
    min_subscribers_per_topic (str[], [])  ... or per topic: '/topic:=N'
    wait_for_nodes (str[], [])      ... and until these nodes' run info is on /ehra/run_info
    wait_for_subscribers_s (float, 2.0)  wall time [s] to wait for the above; then start anyway
                                    (warning) -- or fail with exit 3 if wait_strict is true
    wait_strict (bool, false)
    lockstep_topics (str[], [])     consumer-paced replay: once one message of each of these
    lockstep_topic (str, '')        (published) topics went out -- the three reading messages of
    lockstep_reply_topic (str, '')  a sample, say -- wait for one message on the reply topic
    lockstep_timeout_s (float, 5.0) before going on (exit 4 after this wall time without a
                                    reply); no sample can be lost however slow the consumer is.
                                    lockstep_topic: one topic, the same as a one-entry list
    upgrade_contract_v1 (bool, false) a bag of contract 1 (before sensor_msgs): publish its
                                    measured sensors as the three contract-2 reading messages
                                    (ehra_ros.offline.bag_compat), so today's fdi and controller read them
    exit_linger_s (float, 1.0)      at the end, wait up to this long for reliable subscribers
                                    to acknowledge everything, then exit 0

QoS: as recorded in the bag metadata (reliability, durability); keep-last depth = the
recorded depth but at least 1000 for volatile topics, and every recorded message for
transient_local ones (all latched run info messages stay available to late joiners).

Re-running the FDI on recorded data (another threshold, say): a fresh fdi replaces the
recorded one and is fed the recorded measured sensors; everything else except the recorded
fdi outputs and the recorded fdi run info is replayed, so the new bag is analysed like the
original.  ``ehra replay-fdi BAG OUT [--threshold-deg 3.0]`` runs exactly this (domain,
recorder stop time and the fdi parameters taken from BAG's run info); the player
command it runs is written to ``<OUT>.logs/commands.txt``.

Why each piece: fdi runs with recording:=false, so it announces its run info once the
recorder (alone) matches its outputs; the player starts only after that announcement and
once the fdi and the recorder match the three measured reading topics (2 subscribers each),
so no sample precedes a subscriber; lockstep on the three readings of a sample with f_s_hat
as the reply means the player never outruns the fdi; rate 0.5 keeps the messages of a step
within what the recorder writes (faster and it drops messages under load -- `ehra
replay-fdi` then fails its completeness check).
"""
from __future__ import annotations

import sys
import time

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from ..ros import contract
from ..offline.bag_compat import ContractV1Upgrade
from ..ros.cdr import CdrError
from ..offline.playback import BagSource, PlaybackError, parse_remaps, wall_offset_s
from ..ros.life_cycle import request_shutdown, run_node, wait_for_acknowledgements
from ..ros.parameters import ParameterSpec, declare_parameters
from ..ros.qos import LATCHED_QOS
from ..ros.messages import import_message_class

PARAMETERS = (
    ParameterSpec('bag_path', '', 'bag directory to play (required)'),
    ParameterSpec('rate', 1.0, 'playback speed factor (recorded seconds per wall second)', 1e-3, 1e6),
    ParameterSpec('topics', [''], 'recorded topics to play; empty = all', type=list),
    ParameterSpec('exclude_topics', [''], 'recorded topics not to play', type=list),
    ParameterSpec('exclude_run_info_of', [''], 'node names whose recorded run info is not replayed', type=list),
    ParameterSpec('remap', [''], "'/from:=/to' entries: publish a recorded topic under another name", type=list),
    ParameterSpec('loop', False, 'start over at the end of the bag'),
    ParameterSpec('min_subscribers', 0, 'subscribers every played topic needs before playback starts', 0, 1000),
    ParameterSpec('min_subscribers_per_topic', [''], "'/topic:=N' entries overriding min_subscribers",
                  type=list),
    ParameterSpec('wait_for_nodes', [''], 'node names whose run info must be on /ehra/run_info before start',
                  type=list),
    ParameterSpec('wait_for_subscribers_s', 2.0, 'wall time [s] to wait for subscribers and nodes', 0.0, 3600.0),
    ParameterSpec('wait_strict', False, 'exit 3 if the wait times out (default: start anyway)'),
    ParameterSpec('lockstep_topic', '', 'published topic whose every message waits for a reply (consumer-paced)'),
    ParameterSpec('lockstep_topics', [''], 'published topics: once one message of each went out, wait for a reply',
                  type=list),
    ParameterSpec('upgrade_contract_v1', False, 'publish a contract-1 bag\'s measured sensors as contract-2 '
                  'reading messages'),
    ParameterSpec('lockstep_reply_topic', '', 'topic on which one reply per lockstep message is awaited'),
    ParameterSpec('lockstep_timeout_s', 5.0, 'wall time [s] to wait for a reply before failing (exit 4)',
                  0.01, 3600.0),
    ParameterSpec('exit_linger_s', 1.0, 'wall time [s] to wait for acknowledgements at the end', 0.0, 60.0),
)

#: Playback timer period [s] (wall time); every due message is published at each tick.
TICK_PERIOD_S = 0.0005
#: Keep-last depth of volatile publishers: a slow subscriber loses nothing.  As the graph's
#: step topics (qos.STEP_QOS): a recorder that lags a replay by up to 10 000 messages
#: of a topic (the replay of a contract-2 bag carries ~15 messages per step) still gets all.
VOLATILE_DEPTH = 10000


def _strings(values) -> list[str]:
    """A string-array parameter without the '' placeholder that makes its type an array."""
    return [v for v in values if v]


def _topic_counts(entries: list[str]) -> dict[str, int]:
    counts = {}
    for entry in entries:
        topic, sep, count = entry.partition(':=')
        if not sep or not count.strip().isdigit():
            raise PlaybackError(f"min_subscribers_per_topic entry {entry!r} is not of the form '/topic:=N'")
        counts[topic] = int(count)
    return counts


class Player(Node):
    """Republishes a bag's messages in recorded order at ``rate``, driving /clock."""

    NODE_NAME = 'player'

    def __init__(self):
        super().__init__(self.NODE_NAME)
        p = declare_parameters(self, PARAMETERS)
        if not p['bag_path']:
            raise ValueError('parameter bag_path is required (the bag directory to play)')
        self.rate = p['rate']
        self.loop = p['loop']
        self.lockstep_topics = set(_strings(p['lockstep_topics']) + _strings([p['lockstep_topic']]))
        self.upgrade = ContractV1Upgrade() if p['upgrade_contract_v1'] else None
        self.lockstep_timeout_s = p['lockstep_timeout_s']
        self.exit_linger_s = p['exit_linger_s']
        self.excluded_run_info = set(_strings(p['exclude_run_info_of']))
        try:
            self.source = BagSource(p['bag_path'], _strings(p['topics']), _strings(p['exclude_topics']),
                                    parse_remaps(_strings(p['remap'])))
            per_topic = _topic_counts(_strings(p['min_subscribers_per_topic']))
        except PlaybackError as exc:
            raise ValueError(str(exc)) from None
        self.published_names = {t.recorded_name: self._published(t.recorded_name, t.published_name)
                                for t in self.source.topics}
        played = {name for names in self.published_names.values() for name in names}
        unknown = sorted(self.lockstep_topics - played)
        if unknown:
            raise ValueError(f'lockstep topic(s) {", ".join(unknown)} are not among the published topics')
        if bool(self.lockstep_topics) != bool(p['lockstep_reply_topic']):
            raise ValueError('lockstep_topic and lockstep_reply_topic go together')
        if p['lockstep_reply_topic'] in played:
            raise ValueError(f'lockstep_reply_topic {p["lockstep_reply_topic"]} is also played from the bag: '
                             'exclude it (exclude_topics) so that only the live replies count')

        self.publishers_by_topic = {}
        for topic in self.source.topics:
            depth = max(topic.message_count, 1) if topic.transient_local else max(topic.recorded_depth,
                                                                                    VOLATILE_DEPTH)
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=depth,
                reliability=ReliabilityPolicy.RELIABLE if topic.reliable else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if topic.transient_local else DurabilityPolicy.VOLATILE)
            for name in self.published_names[topic.recorded_name]:
                msgtype = topic.msgtype if name == topic.published_name else contract.topic(name).msgtype
                self.publishers_by_topic[name] = self.create_publisher(import_message_class(msgtype), name, qos)
        self.required_subscribers = {name: per_topic.get(name, p['min_subscribers']) for name in self.publishers_by_topic}

        self.awaited_nodes = set(_strings(p['wait_for_nodes']))
        self.announced_nodes = set()
        if self.awaited_nodes:
            self.create_subscription(String, contract.RUN_INFO, self.on_run_info, LATCHED_QOS)
        self.replies_pending = 0
        self.lockstep_sent = set()   # lockstep topics published since the last wait
        if self.lockstep_topics:
            reply_topic = p['lockstep_reply_topic']
            reply_type = self._advertised_type(reply_topic)
            self.create_subscription(reply_type, reply_topic, self.on_reply,
                                     QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=VOLATILE_DEPTH,
                                                reliability=ReliabilityPolicy.RELIABLE), raw=True)

        self.wall_clock = Clock(clock_type=ClockType.STEADY_TIME)
        self.wait_deadline = time.monotonic() + p['wait_for_subscribers_s']
        self.wait_strict = p['wait_strict']
        self.started = False
        self.finished = False
        self.messages = None
        self.pending = None  # the next (topic, stamp, raw) not yet published
        self.start_wall_s = 0.0
        self.reply_deadline = None
        self.published_count = 0
        self.read_failed = False
        self.start_timer = self.create_timer(0.01, self.try_start, clock=self.wall_clock)
        self.play_timer = None
        self.get_logger().info(
            f'playing {self.source.path} ({self.source.duration_s:.3f} s recorded) at rate {self.rate}: '
            + ', '.join(t.recorded_name + ('' if t.published_name == t.recorded_name else f' -> {t.published_name}')
                        for t in self.source.topics))

    def _advertised_type(self, topic: str):
        """Message class of ``topic``: from the bag if it holds it, else from the graph (waits)."""
        for connection in self.source.reader.connections:
            if connection.topic == topic:
                return import_message_class(connection.msgtype)
        if topic in contract.BY_NAME:
            return import_message_class(contract.topic(topic).msgtype)
        raise ValueError(f'lockstep_reply_topic {topic}: type unknown (not in the bag nor an ehra topic)')

    # --- start-up -------------------------------------------------------------------
    def on_run_info(self, msg: String) -> None:
        info = contract.parse_run_info(msg.data)
        if info is not None:
            self.announced_nodes.add(info['node'])

    def waiting_for(self) -> list[str]:
        missing = [f'node {n}' for n in sorted(self.awaited_nodes - self.announced_nodes)]
        for topic, need in self.required_subscribers.items():
            have = self.publishers_by_topic[topic].get_subscription_count()
            if have < need:
                missing.append(f'{topic} ({have}/{need} subscribers)')
        return missing

    def try_start(self) -> None:
        if self.started:
            return
        missing = self.waiting_for()
        if missing and time.monotonic() < self.wait_deadline:
            return
        if missing:
            if self.wait_strict:
                self.get_logger().error('start-up timed out waiting for ' + ', '.join(missing))
                self.start_timer.cancel()
                request_shutdown(self, 3)
                return
            self.get_logger().warning('starting although still waiting for ' + ', '.join(missing))
        self.started = True
        self.start_timer.cancel()
        self.begin_pass()
        self.play_timer = self.create_timer(TICK_PERIOD_S, self.play, clock=self.wall_clock)
        self.play()

    def begin_pass(self) -> None:
        self.messages = self.source.messages()
        self.pending = self._next_message()
        self.start_wall_s = time.monotonic()

    def _next_message(self):
        """The next message of the bag, or None at its end (and when it cannot be read on:
        said on one line, exit status 1)."""
        try:
            return next(self.messages, None)
        except PlaybackError as exc:
            self.get_logger().error(f'{exc}; stopping after {self.published_count} messages')
            self.read_failed = True
            return None

    def exit_report(self) -> list[str]:
        """The malformed messages skipped (said at exit, never silent)."""
        return [f'{topic}: {count} malformed message(s) skipped (they do not match the contract)'
                for topic, count in sorted(self.source.malformed.items())]

    # --- playback -------------------------------------------------------------------
    def on_reply(self, _raw: bytes) -> None:
        self.replies_pending -= 1
        if self.replies_pending <= 0:
            self.reply_deadline = None
            self.play()

    def play(self) -> None:
        """Publish every message that is due (and not held back by a missing lockstep reply)."""
        if self.finished or not self.started:
            return
        now = time.monotonic()
        first_ns = self.source.first_timestamp_ns
        while self.pending is not None:
            if self.replies_pending > 0:
                if self.reply_deadline is not None and now > self.reply_deadline:
                    self.get_logger().error(f'no reply on the lockstep reply topic within '
                                            f'{self.lockstep_timeout_s} s after message {self.published_count}')
                    self.stop(4)
                return
            topic, stamp_ns, raw = self.pending
            if now < self.start_wall_s + wall_offset_s(stamp_ns, first_ns, self.rate):
                return
            if not (topic == contract.RUN_INFO and self._is_excluded_run_info(raw)):
                for name, payload in self._outgoing(topic, raw):
                    self.publishers_by_topic[name].publish(payload)
                    self.published_count += 1
                    if name in self.lockstep_topics:
                        self.lockstep_sent.add(name)
                        if self.lockstep_sent == self.lockstep_topics:
                            self.lockstep_sent.clear()
                            self.replies_pending += 1
                            self.reply_deadline = time.monotonic() + self.lockstep_timeout_s
            self.pending = self._next_message()
            now = time.monotonic()
        if self.read_failed:
            self.stop(1)
            return
        if self.loop:
            self.begin_pass()
            return
        self.get_logger().info(f'end of bag: {self.published_count} messages published')
        self.stop(0)

    def _published(self, recorded: str, published: str) -> tuple[str, ...]:
        """The topics a recorded topic is published as (three for an upgraded v1 sample)."""
        names = self.upgrade.published_topics(recorded) if self.upgrade is not None else (recorded,)
        return (published,) if names == (recorded,) else names

    def _outgoing(self, topic: str, raw: bytes) -> list[tuple[str, bytes]]:
        names = self.published_names[topic]
        if self.upgrade is None:
            return [(names[0], raw)]
        try:
            converted = self.upgrade(topic, raw)
        except CdrError as error:
            self.get_logger().error(f'{topic}: message not upgraded, skipped ({error})')
            return []
        return [(names[0], payload) if name == topic else (name, payload) for name, payload in converted]

    def _is_excluded_run_info(self, raw: bytes) -> bool:
        if not self.excluded_run_info:
            return False
        info = contract.parse_run_info(_deserialize_string(raw))
        return info is not None and info['node'] in self.excluded_run_info

    def stop(self, code: int) -> None:
        self.finished = True
        if self.play_timer is not None:
            self.play_timer.cancel()
        if code == 0 and self.exit_linger_s > 0:
            wait_for_acknowledgements(self, self.exit_linger_s)
        request_shutdown(self, code)

    def finalize(self) -> None:
        self.source.close()


def _deserialize_string(raw: bytes) -> str:
    from rclpy.serialization import deserialize_message

    return deserialize_message(raw, String).data


def main(args=None):
    sys.exit(run_node(Player, args))


if __name__ == '__main__':
    main()
