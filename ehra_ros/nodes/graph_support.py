"""What the simulation nodes share: rig-wide parameters, dataclass-declared parameters,
Float64MultiArray layouts and the start-up handshake.

Start-up handshake (lockstep must not lose the first samples on volatile topics): each
node publishes its run info on the latched RUN_INFO topic only once every one of its
publishers has matched the subscribers it expects (the recorder included when
``recording`` is true).  The plant starts stepping when it holds the run info of the
fault injector, the FDI and the controller, and its own publishers are matched too.
"""
from __future__ import annotations

import dataclasses
import json
import struct
import time
from dataclasses import dataclass, fields

from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

from ..core.config import resolve_scenario
from ..core.parameters import ConfigError, from_mapping, parameter_infos
from ..core.scenario import Scenario, load_scenario
from ..ros_common import LATCHED_QOS, ParameterSpec, declare_parameters
from .. import topics

SIMULATION_NODES = ('fault_injector', 'fdi', 'controller')


@dataclass(frozen=True)
class RigSettings:
    control_period_s: float
    scenario_path: str
    scenario: Scenario
    recording: bool


def declare_rig_parameters(node) -> RigSettings:
    """control_period_s, scenario and recording: the parameters of config/rig.yaml."""
    values = declare_parameters(node, [
        ParameterSpec('control_period_s', 0.001, 'control period T [s]; a whole multiple of the plant step',
                      1.0e-5, 0.1),
        ParameterSpec('scenario', 'case3', 'scenario name in config/scenarios/ or path to a scenario YAML'),
        ParameterSpec('recording', True, 'a recorder is part of the graph: wait for it before stepping'),
        ParameterSpec('duration_s', 0.0, 'run length [s]; 0 = the scenario\'s duration_s', 0.0, 3600.0),
    ])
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


class LayoutPublisher:
    """Publishes a Float64MultiArray with a fixed, labelled layout (see ehra_ros.topics).

    The message is serialized here: the CDR bytes of the constant layout are computed
    once and only the doubles are packed per step (``publish`` accepts serialized bytes),
    which saves the Python-to-C message conversion on the step path.
    """

    def __init__(self, node, topic: str, qos):
        self.publisher = node.create_publisher(Float64MultiArray, topic, qos)
        names = topics.LAYOUTS[topic]
        self.size = len(names)
        template = Float64MultiArray()
        template.layout.dim = [MultiArrayDimension(label=','.join(names), size=len(names), stride=len(names))]
        template.data = [0.0] * self.size
        self._prefix, self._packer = _cdr_prefix(template, self.size)

    def publish(self, values) -> None:
        self.publisher.publish(self._prefix + self._packer.pack(*values))


def _cdr_prefix(template, size: int):
    """Serialized ``template`` without its trailing ``size`` doubles, checked round trip."""
    raw = serialize_message(template)
    packer = struct.Struct(f'<{size}d')
    if raw[:2] != b'\x00\x01':
        raise RuntimeError('expected little-endian CDR from the rmw')
    prefix = raw[:-packer.size]
    probe = [float(i) + 0.5 for i in range(size)]
    if list(deserialize_message(prefix + packer.pack(*probe), type(template)).data) != probe:
        raise RuntimeError('Float64MultiArray layout serialization check failed')
    return prefix, packer


def subscribe_layout(node, topic: str, callback, qos):
    """Subscribe to a layout topic; ``callback`` gets the tuple of its doubles.

    Takes the raw CDR and unpacks the trailing doubles when the message has the
    expected little-endian form; anything else (another publisher's layout, big-endian)
    is deserialized in full.
    """
    size = len(topics.LAYOUTS[topic])

    def on_raw(raw: bytes) -> None:
        values = topics.trailing_doubles(raw, size)
        if values is not None:
            callback(values)
            return
        values = tuple(deserialize_message(raw, Float64MultiArray).data)
        if len(values) != size:
            node.get_logger().error(f'{topic}: expected {size} values, got {len(values)}; message dropped')
            return
        callback(values)

    return node.create_subscription(Float64MultiArray, topic, on_raw, qos, raw=True)


class Announcer:
    """Publishes this node's run info (latched) once its publishers are matched."""

    def __init__(self, node, rig: RigSettings, requirements: list[tuple], run_info: dict, on_ready=None):
        self.node = node
        self.requirements = requirements  # (publisher, minimum subscriber count)
        self.publisher = node.create_publisher(String, topics.RUN_INFO, LATCHED_QOS)
        self.run_info = dict(run_info, node=node.get_name(), rig={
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


def subscriber_need(consumers: int, recording: bool) -> int:
    """Subscribers a step publisher must see: its consumers plus the recorder."""
    return consumers + (1 if recording else 0)
