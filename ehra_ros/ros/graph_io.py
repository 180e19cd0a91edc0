"""A simulation node's topics as the contract lists them (``GraphIo``): publishers and
subscriptions from the contract table, the CDR fast paths of the step topics, the foreign-
publisher check, and the subscriber counts the start-up handshake waits for.

Start-up handshake (lockstep must not lose the first samples on volatile topics): each
node publishes its run info on the latched RUN_INFO topic only once every one of its
publishers has matched the subscribers it expects (the recorder included when
``recording`` is true).  The plant starts stepping when it holds the run info of the
fault injector, the FDI and the controller from the rig's own nodes, the recorder's
readiness, and its own publishers are matched by the rig's subscribers, node by node
(ehra_ros.ros.startup).
"""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import String

from . import contract, messages
from .cdr import CdrError
from ..model.rig import RUN_MODES
from .publisher_identity import AVAILABLE as PUBLISHER_IDENTITY_AVAILABLE
from .publisher_identity import gid_text, make_sourced_subscription
from .life_cycle import request_shutdown, steady_clock
from .messages import import_message_class
from .parameters import RigSettings
from .qos import LATCHED_READER_QOS, QOS_BY_NAME


#: Exit status of a node that stopped a lockstep run because a foreign publisher was matched
#: on one of its loop topics (said on one line and on /diagnostics).
FOREIGN_PUBLISHER_EXIT_CODE = 7
#: The graph API's name of an endpoint whose node discovery has not named yet, and how long a
#: foreign publisher's report waits for its name (its samples are dropped meanwhile) [s].
UNKNOWN_NODE_NAME = '_NODE_NAME_UNKNOWN_'
NAMING_WAIT_S = 1.0


def endpoint_node_name(info) -> str:
    """'/namespace/node' of a graph API TopicEndpointInfo."""
    namespace = info.node_namespace.rstrip('/')
    return f'{namespace}/{info.node_name}'


class GraphIo:
    """A graph node's publishers and subscriptions, as the contract table lists them for
    its role: the message type and QoS come from ehra_ros.ros.contract, and so do the
    subscriber counts each publisher waits for at start-up (:meth:`requirements`).

    Subscriptions take the raw CDR (decoded by ehra_ros.ros.messages, no rclpy message
    conversion); a message that does not decode is dropped, counted per topic and
    logged (the first one and every 1000th), never raised into the executor.
    """

    def __init__(self, node, rig: RigSettings, role: str):
        self.node = node
        self.rig = rig
        self.role = role
        self.use_sim_time = bool(node.get_parameter('use_sim_time').value)
        self.publishers: dict[str, object] = {}
        self.malformed: dict[str, int] = {}
        self.implausible: dict[str, int] = {}   # topic -> values beyond contract.PLAUSIBLE_ABS (read as NaN)
        self.off_grid: dict[str, int] = {}      # topic -> samples stamped off the control grid (dropped)
        self.assemblers: dict[str, messages.StepAssembler] = {}
        # Publisher identity (module docstring of ehra_ros.ros.publisher_identity, README "Foreign
        # publishers"): topic -> (node name, GID) of the publisher this node acts on.
        self.expected_publishers: dict[str, tuple[str, bytes]] = {}
        self.foreign: dict[str, int] = {}          # topic -> foreign (or unattributable) samples dropped
        self.received: dict[str, int] = {}         # topic -> samples taken, before any check
        self.reported_foreign: set = set()          # (topic, gid) already on /diagnostics
        self.mode = None if role != 'plant' else 'lockstep'   # the plant's mode (its announcement)
        for entry in contract.published_by(role):
            self.publisher(entry.name)
        self.publisher(contract.DIAGNOSTICS)   # before stepping, so the recorder has it when an event comes
        if role != 'plant':
            node.create_subscription(String, contract.RUN_INFO, self._on_run_info, LATCHED_READER_QOS)
        node.exit_report = self.exit_report  # run_node prints it at exit

    def _on_run_info(self, msg: String) -> None:
        info = contract.parse_run_info(msg.data)
        if self.mode is None and info is not None and info['node'] == 'plant' and info.get('mode') in RUN_MODES:
            self.mode = info['mode']

    def publisher(self, name: str):
        if name not in self.publishers:
            entry = contract.topic(name)
            self.publishers[name] = self.node.create_publisher(
                import_message_class(entry.msgtype), name, QOS_BY_NAME[entry.qos][0])
        return self.publishers[name]

    def subscribe(self, name: str, on_raw):
        """Subscribe raw to ``name`` (a loop topic); ``on_raw(raw)`` may raise CdrError for a
        malformed message.

        Only the graph's own publisher's samples reach ``on_raw``.  While one publisher is
        matched (the normal case) every sample is its; the first one teaches this node that
        publisher's node name and GID (the graph API).  When a second publisher is matched
        (checked on every sample: the subscription's matched count, ~1 us) the sample at hand
        is dropped (it cannot be attributed), the foreign publisher is named on /diagnostics
        (ERROR) and in the log, and then: lockstep, the node stops with
        FOREIGN_PUBLISHER_EXIT_CODE; realtime, the topic is taken through a
        SourcedSubscription (each sample's publisher GID) and foreign samples are dropped and
        counted while the loop goes on.  The switch is made before the plain subscription is
        retired, and before the foreign publisher is named: the own publisher's samples keep
        coming through it."""
        entry = contract.topic(name)
        logger = self.node.get_logger()
        msg_type = import_message_class(entry.msgtype)
        qos = QOS_BY_NAME[entry.qos][1]
        state = {'subscription': None, 'sourced': False}

        def act(raw: bytes) -> None:
            try:
                on_raw(raw)
            except CdrError as error:
                count = self.malformed[name] = self.malformed.get(name, 0) + 1
                if count % 1000 == 1:
                    logger.error(f'{name}: malformed message dropped ({error}); {count} so far')

        def only_publisher(raw: bytes) -> None:
            if state['sourced']:
                return   # retiring (realtime): the sourced subscription beside it takes every sample
            self.received[name] = self.received.get(name, 0) + 1
            if state['subscription'].get_publisher_count() > 1 or not self._expects_the_only_publisher(name):
                self.foreign[name] = self.foreign.get(name, 0) + 1
                self._foreign_publisher(name, state)
                return
            act(raw)

        def sourced(raw: bytes, gid: bytes) -> None:
            self.received[name] = self.received.get(name, 0) + 1
            expected = self.expected_publishers.get(name)
            if expected is None or gid != expected[1]:
                self.foreign[name] = self.foreign.get(name, 0) + 1
                if (name, gid) not in self.reported_foreign:
                    self._foreign_publisher(name, state)
                return
            act(raw)

        state['subscription'] = self.node.create_subscription(msg_type, name, only_publisher, qos, raw=True)
        state['make_sourced'] = lambda: make_sourced_subscription(self.node, msg_type, name, qos, sourced)
        return state['subscription']

    def _expects_the_only_publisher(self, name: str) -> bool:
        """True when the topic's one publisher is the one this node learnt (learning it on the
        first sample); False when the graph shows another or none yet."""
        expected = self.expected_publishers.get(name)
        if expected is not None:
            return True   # one matched publisher, learnt before: itself (a new one would make two)
        infos = self.node.get_publishers_info_by_topic(name)
        if len(infos) != 1:
            return False
        self.expected_publishers[name] = (endpoint_node_name(infos[0]), bytes(infos[0].endpoint_gid))
        return True

    def _foreign_publisher(self, name: str, state: dict) -> None:
        """Name the publishers that are not the learnt one on /diagnostics, then stop (lockstep)
        or switch the topic to per-sample identity (realtime)."""
        if self.mode == 'realtime' and not state['sourced'] and PUBLISHER_IDENTITY_AVAILABLE:
            self._switch_to_sourced(state)
        infos = self.node.get_publishers_info_by_topic(name)
        if any(i.node_name == UNKNOWN_NODE_NAME for i in infos) and self._await_names(name, state):
            return   # its samples are dropped meanwhile; named (or given up on) within NAMING_WAIT_S
        expected = self.expected_publishers.get(name)
        if expected is None:   # a second publisher before the first sample: the contract's producer, if unique
            producer = contract.topic(name).producer
            own = [i for i in infos if i.node_name == producer]
            if len(own) == 1:
                expected = self.expected_publishers[name] = (endpoint_node_name(own[0]), bytes(own[0].endpoint_gid))
        foreign = [i for i in infos if expected is None or bytes(i.endpoint_gid) != expected[1]]
        new = [i for i in foreign if (name, bytes(i.endpoint_gid)) not in self.reported_foreign]
        if not new and (expected is not None or (name, None) in self.reported_foreign):
            return
        self.reported_foreign.update((name, bytes(i.endpoint_gid)) for i in new)
        self.reported_foreign.add((name, None))
        nodes = ', '.join(f'{endpoint_node_name(i)} (gid {gid_text(i.endpoint_gid)})' for i in (new or foreign)) or '?'
        own = f'the graph\'s own is {expected[0]}' if expected else 'the graph\'s own cannot be told apart'
        lockstep = self.mode != 'realtime'
        message = (f'foreign publisher on {name}: {nodes}; {own}; its samples are dropped'
                   + ('; lockstep run stopped' if lockstep else ''))
        self.node.get_logger().error(message)
        self.report(DiagnosticStatus.ERROR, f'ehra/{self.role}/foreign_publisher', message, {
            'topic': name, 'foreign_nodes': ','.join(endpoint_node_name(i) for i in foreign),
            'foreign_gids': ','.join(gid_text(i.endpoint_gid) for i in foreign),
            'expected_node': expected[0] if expected else '', 'mode': self.mode or 'unknown'})
        if lockstep:
            request_shutdown(self.node, FOREIGN_PUBLISHER_EXIT_CODE)

    def _switch_to_sourced(self, state: dict) -> None:
        """Take the topic through a SourcedSubscription from now on; the plain one is destroyed
        once the new one has matched as many publishers (samples meanwhile: the new one's), not
        from inside its own callback."""
        state['sourced'] = True
        plain = state['subscription']
        sourced = state['subscription'] = state['make_sourced']()

        def retire() -> None:
            if sourced.get_publisher_count() < plain.get_publisher_count():
                return
            timer.cancel()
            self.node.destroy_subscription(plain)
        timer = self.node.create_timer(0.001, retire, clock=steady_clock())

    def _await_names(self, name: str, state: dict) -> bool:
        """True while discovery has not named every publisher of ``name`` yet (it delivers an
        endpoint before its node's name): retried every 20 ms for up to NAMING_WAIT_S."""
        now = time.monotonic()
        deadline = state.setdefault('naming_deadline', now + NAMING_WAIT_S)
        if now >= deadline:
            return False
        if state.get('naming_timer') is None:
            def retry() -> None:
                state['naming_timer'].cancel()
                state['naming_timer'] = None
                self._foreign_publisher(name, state)
            state['naming_timer'] = self.node.create_timer(0.02, retry, clock=steady_clock())
        return True

    def report(self, level, status_name: str, message: str, values: dict) -> None:
        """One DiagnosticStatus on /diagnostics, stamped with the node's latest sim time."""
        status = DiagnosticStatus(level=level, name=status_name, message=message,
                                  hardware_id=f'ehra_{self.role}',
                                  values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.node.get_clock().now().to_msg()
        array.header.frame_id = contract.FRAME_ID
        self.publisher(contract.DIAGNOSTICS).publish(array)

    def count(self, counter: dict, name: str, what: str) -> None:
        """One more sample of ``name`` in ``counter`` (implausible, off_grid, ...), logged on the
        first and every 1000th."""
        total = counter[name] = counter.get(name, 0) + 1
        if total % 1000 == 1:
            self.node.get_logger().warning(f'{name}: {what}; {total} so far')

    def subscribe_readings(self, names: tuple[str, ...], on_step, extra_parts: tuple[str, ...] = ()):
        """Subscribe to the three reading topics ``names``; ``on_step(time_s, parts)`` gets each
        sample once all its parts (and ``extra_parts``) of one stamp are in (rules in
        ehra_ros.ros.messages).  Returns ``feed(part, stamp, value, topic)`` for the extra parts.

        Every part is checked against the contract first: its layout (a malformed one is
        dropped, GraphIo.subscribe), its stamp (off the control grid: no sample of this rig,
        dropped and counted, so it can never complete a step of its own) and its values
        (beyond contract.PLAUSIBLE_ABS: NaN, a failed read-out under the NaN rules, counted)."""
        assembler = messages.StepAssembler(messages.READING_PARTS + tuple(extra_parts))
        self.assemblers[names[0]] = assembler
        period = self.rig.control_period_s

        def feed(part: str, stamp: int, value, topic: str) -> None:
            if not messages.on_control_grid(stamp, period):
                self.count(self.off_grid, topic, f'sample stamped {stamp} ns, off the control grid: dropped')
                return
            done = assembler.add(part, stamp, value)
            if done is not None:
                on_step(messages.sample_time_s(done[0], period), done[1])

        def on_reading(part: str, name: str, raw: bytes) -> None:
            stamp, value, implausible = messages.decode_reading_part(part, raw, name if part == 'joint_state'
                                                                     else contract.MEASURED_JOINT_STATE)
            if implausible:
                self.count(self.implausible, name, f'implausible reading at {stamp} ns: read as NaN')
            feed(part, stamp, value, name)

        for part, name in zip(messages.READING_PARTS, names):
            self.subscribe(name, lambda raw, part=part, name=name: on_reading(part, name, raw))
        return feed

    def exit_report(self) -> list[str]:
        """What this node dropped (malformed messages, late / given-up / duplicate parts): said at
        exit, never silent."""
        lines = [f'{name}: {count} malformed message(s) dropped' for name, count in self.malformed.items()]
        lines += [f'{name}: {count} implausible value(s) read as NaN (failed read-outs)'
                  for name, count in self.implausible.items()]
        lines += [f'{name}: {count} sample(s) stamped off the control grid dropped' for name, count in self.off_grid.items()]
        lines += [f'{name}: {count} sample(s) of a foreign publisher (or while one was matched) dropped'
                  for name, count in self.foreign.items()]
        for name, assembler in self.assemblers.items():
            if assembler.dropped:
                lines.append(f'samples from {name.rsplit("/", 1)[0]}: {assembler.late} late, {assembler.given_up} '
                             f'given up (incomplete), {assembler.duplicates} duplicate part(s) dropped')
        return lines

    def every_sample_dropped(self, steps_computed: int) -> str | None:
        """node_reports.every_sample_dropped_line of this node's inputs."""
        from .node_reports import every_sample_dropped_line

        given_up = sum(a.given_up + a.late for a in self.assemblers.values())
        return every_sample_dropped_line(self.received, steps_computed, {
            'of a foreign publisher': sum(self.foreign.values()), 'malformed': sum(self.malformed.values()),
            'off the control grid': sum(self.off_grid.values()), 'incomplete or late': given_up})

    def subscriber_nodes(self, name: str) -> list[str]:
        """The node names (one per subscription) the start-up waits for on ``name``."""
        if contract.topic(name).producer == '*':
            return [contract.RECORDER] if self.rig.recording else []   # /diagnostics: the recorder only
        return contract.subscriber_nodes(name, self.rig.recording, self.use_sim_time)

    def requirements(self) -> list[tuple]:
        """(publisher, subscribers it needs) for the start-up handshake."""
        recording = self.rig.recording
        needs = []
        for name, publisher in self.publishers.items():
            if contract.topic(name).producer == '*':
                need = 1 if recording else 0   # /diagnostics: the recorder only
            else:
                need = contract.subscriber_count(name, recording, self.use_sim_time)
            needs.append((publisher, need))
        return needs
