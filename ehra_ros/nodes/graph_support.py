"""What the simulation nodes share: rig-wide parameters, dataclass-declared parameters,
their topics as the contract lists them, and the start-up handshake.

Start-up handshake (lockstep must not lose the first samples on volatile topics): each
node publishes its run info on the latched RUN_INFO topic only once every one of its
publishers has matched the subscribers it expects (the recorder included when
``recording`` is true).  The plant starts stepping when it holds the run info of the
fault injector, the FDI and the controller, and its own publishers are matched too.
"""
from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, fields

from std_msgs.msg import String

from .. import contract, messages
from ..cdr import CdrError
from ..core.config import resolve_scenario
from ..core.parameters import ConfigError, from_mapping, parameter_infos
from ..core.scenario import Scenario, load_scenario
from ..ros_common import LATCHED_QOS, QOS_BY_NAME, ParameterSpec, declare_parameters
from ..topic_tools import import_message_class


@dataclass(frozen=True)
class RigSettings:
    control_period_s: float
    scenario_path: str
    scenario: Scenario
    recording: bool


def declare_rig_parameters(node) -> RigSettings:
    """The rig-wide parameters of config/rig.yaml (ehra_ros.contract.RIG_PARAMETERS)."""
    values = declare_parameters(node, [ParameterSpec(p.name, p.default, p.description, p.minimum, p.maximum)
                                       for p in contract.RIG_PARAMETERS])
    path = resolve_scenario(values['scenario'])
    scenario = load_scenario(path)
    if values['duration_s'] > 0.0:
        scenario = dataclasses.replace(scenario, duration_s=values['duration_s'])
    return RigSettings(values['control_period_s'], str(path), scenario, values['recording'])


def dataclass_specs(cls, prefix: str = '', defaults=None, only=None) -> list[ParameterSpec]:
    """One ParameterSpec per field of a core parameter dataclass (description and range);
    ``only``: just the fields of these names."""
    instance = defaults if defaults is not None else cls()
    infos = parameter_infos(cls)
    specs = []
    for f in fields(cls):
        if only is not None and f.name not in only:
            continue
        value = getattr(instance, f.name)
        if isinstance(value, tuple):
            value = [float(v) for v in value]
        pinfo = infos.get(f.name)
        specs.append(ParameterSpec(prefix + f.name, value, pinfo.description if pinfo else f.name,
                                   pinfo.minimum if pinfo else None, pinfo.maximum if pinfo else None))
    return specs


def declare_dataclass(node, cls, prefix: str = '', defaults=None):
    """Declare the fields of ``cls`` as parameters '<prefix><field>' and build it (validated)."""
    values = declare_parameters(node, dataclass_specs(cls, prefix, defaults))
    return dataclass_from_parameters(cls, values, prefix, node.get_name())


def dataclass_from_parameters(cls, values: dict, prefix: str, source: str):
    mapping = {}
    for f in fields(cls):
        value = values[prefix + f.name]
        mapping[f.name] = tuple(value) if isinstance(getattr(cls(), f.name), tuple) else value
    try:
        return from_mapping(cls, mapping, source)
    except ConfigError as exc:
        raise ConfigError(f'{source}: {exc}' if not str(exc).startswith(source) else str(exc)) from None


class GraphIo:
    """A graph node's publishers and subscriptions, as the contract table lists them for
    its role: the message type and QoS come from ehra_ros.contract, and so do the
    subscriber counts each publisher waits for at start-up (:meth:`requirements`).

    Subscriptions take the raw CDR (decoded by ehra_ros.messages, no rclpy message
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
        for entry in contract.published_by(role):
            self.publisher(entry.name)
        node.exit_report = self.exit_report  # run_node prints it at exit

    def publisher(self, name: str):
        if name not in self.publishers:
            entry = contract.topic(name)
            self.publishers[name] = self.node.create_publisher(
                import_message_class(entry.msgtype), name, QOS_BY_NAME[entry.qos][0])
        return self.publishers[name]

    def subscribe(self, name: str, on_raw):
        """Subscribe raw to ``name``; ``on_raw(raw)`` may raise CdrError for a malformed message."""
        entry = contract.topic(name)
        logger = self.node.get_logger()

        def guarded(raw: bytes) -> None:
            try:
                on_raw(raw)
            except CdrError as error:
                count = self.malformed[name] = self.malformed.get(name, 0) + 1
                if count % 1000 == 1:
                    logger.error(f'{name}: malformed message dropped ({error}); {count} so far')

        return self.node.create_subscription(import_message_class(entry.msgtype), name, guarded,
                                             QOS_BY_NAME[entry.qos][1], raw=True)

    def count(self, counter: dict, name: str, what: str) -> None:
        """One more sample of ``name`` in ``counter`` (implausible, off_grid, ...), logged on the
        first and every 1000th."""
        total = counter[name] = counter.get(name, 0) + 1
        if total % 1000 == 1:
            self.node.get_logger().warning(f'{name}: {what}; {total} so far')

    def subscribe_readings(self, names: tuple[str, ...], on_step, extra_parts: tuple[str, ...] = ()):
        """Subscribe to the three reading topics ``names``; ``on_step(time_s, parts)`` gets each
        sample once all its parts (and ``extra_parts``) of one stamp are in (rules in
        ehra_ros.messages).  Returns ``feed(part, stamp, value, topic)`` for the extra parts.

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
        for name, assembler in self.assemblers.items():
            if assembler.dropped:
                lines.append(f'samples from {name.rsplit("/", 1)[0]}: {assembler.late} late, {assembler.given_up} '
                             f'given up (incomplete), {assembler.duplicates} duplicate part(s) dropped')
        return lines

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


class Announcer:
    """Publishes this node's run info (latched) once its publishers are matched: the
    announcement of the contract's join protocol (contract.ANNOUNCEMENT_SCHEMA: role = the
    node name, ``name`` = the label of its method, default the node name) plus ``run_info``."""

    def __init__(self, node, rig: RigSettings, requirements: list[tuple], run_info: dict, on_ready=None,
                 name: str | None = None):
        self.node = node
        self.requirements = requirements  # (publisher, minimum subscriber count)
        self.publisher = node.create_publisher(String, contract.RUN_INFO, LATCHED_QOS)
        self.run_info = dict(run_info, node=node.get_name(), name=name or node.get_name(),
                             contract_version=contract.CONTRACT_VERSION, rig={
            'control_period_s': rig.control_period_s, 'scenario_file': rig.scenario_path,
            'duration_s': rig.scenario.duration_s, 'recording': rig.recording})
        self.on_ready = on_ready
        self.ready = False
        self.timer = node.create_timer(0.02, self._check, clock=steady_clock())

    def _check(self) -> None:
        if self.ready:
            return
        if all(pub.get_subscription_count() >= need for pub, need in self.requirements):
            self.ready = True
            self.timer.cancel()
            self.node.ready_cpu_s = time.process_time()  # start-up ends here (CPU after it: `ehra bench`)
            self.publisher.publish(String(data=json.dumps(self.run_info, default=_jsonable)))
            if self.on_ready is not None:
                self.on_ready()


def _jsonable(value):
    if isinstance(value, tuple):
        return list(value)
    if hasattr(value, '__dataclass_fields__'):
        from dataclasses import asdict

        return asdict(value)
    raise TypeError(f'cannot serialise {value!r}')


def steady_clock():
    """Wall-time clock for start-up timers (node timers would follow /clock otherwise)."""
    from rclpy.clock import Clock, ClockType

    return Clock(clock_type=ClockType.STEADY_TIME)
