"""The graph's messages to and from the model's values, and the pairing of one step's
messages by stamp (pure: no ROS import; the nodes call it, tests run it alone).

A sensor sample travels as three messages of one stamp (sensor_msgs/JointState of the
vane and one sensor_msgs/FluidPressure per chamber, see ehra_ros.ros.contract); a consumer
feeds each message it receives to a :class:`StepAssembler`, which hands back the whole
step once every part of that stamp is in.  What it does with a missing or late part:

* a step is complete only with every part at the same stamp (exact nanoseconds);
* a part whose stamp is at or before the last completed step is *late*: dropped and
  counted (its step was completed or given up already);
* when a step completes, every older incomplete step is given up: dropped and counted
  (its missing part was lost or will come late); the newer one is used;
* a second part of the same kind and stamp is a *duplicate*: dropped and counted;
* at most ``max_pending`` steps wait at once (oldest given up first), so a foreign
  publisher with stamps of its own cannot grow the table.

In lockstep no part is ever missing, late or duplicate (the plant publishes sample k+1
only after the command for k), so nothing is dropped; in realtime a dropped step is
one the plant covers with its zero-order hold.
"""
from __future__ import annotations

import collections
import importlib
import math
from typing import NamedTuple

from . import cdr, contract
from ..model.plant import SensorSample

READING_PARTS = ('joint_state', 'chamber_1_pressure', 'chamber_2_pressure')


def sample_time_s(stamp_ns: int, control_period_s: float) -> float:
    """The sample time a stamp stands for: k T when the stamp is on the control grid (the
    plant's own float, so lockstep stays bit-identical to the in-process runner), else
    the stamp in seconds."""
    k = round(stamp_ns / (control_period_s * 1e9))
    t = k * control_period_s
    return t if contract.seconds_to_stamp(t) == divmod(stamp_ns, 1_000_000_000) else stamp_ns * 1e-9


def stamp_ns(time_s: float) -> int:
    sec, nanosec = contract.seconds_to_stamp(time_s)
    return sec * 1_000_000_000 + nanosec


def hydraulic_torque_N_m(displacement_m3_rad: float, chamber_1_pressure_Pa: float,
                         chamber_2_pressure_Pa: float) -> float:
    """A (P1 - P2): the torque the chamber pressures put on the vane [N m] (JointState effort)."""
    return displacement_m3_rad * (chamber_1_pressure_Pa - chamber_2_pressure_Pa)


def encode_readings(sample: SensorSample, displacement_m3_rad: float,
                    variances_Pa2: tuple[float, float] = (0.0, 0.0)) -> tuple[bytes, bytes, bytes]:
    """The three reading messages of ``sample`` (JointState, chamber 1, chamber 2)."""
    stamp = stamp_ns(sample.time_s)
    p1, p2 = sample.chamber_1_pressure_Pa, sample.chamber_2_pressure_Pa
    frame = contract.FRAME_ID
    return (cdr.encode_joint_state(stamp, frame, (contract.VANE_JOINT,), (sample.angle_rad,),
                                   (sample.velocity_rad_s,), (hydraulic_torque_N_m(displacement_m3_rad, p1, p2),)),
            cdr.encode_fluid_pressure(stamp, frame, p1, variances_Pa2[0]),
            cdr.encode_fluid_pressure(stamp, frame, p2, variances_Pa2[1]))


def plausible(kind: str, value: float) -> float:
    """``value``, or NaN (a failed read-out) when it is finite and beyond contract.PLAUSIBLE_ABS
    for its kind; NaN and inf stay as they are (read-out failures already)."""
    return math.nan if math.isfinite(value) and abs(value) > contract.PLAUSIBLE_ABS[kind] else value


def on_control_grid(stamp: int, control_period_s: float) -> bool:
    """True when ``stamp`` [ns] is a sample time k T (k >= 0) as the plant stamps them."""
    return stamp >= 0 and stamp_ns(round(stamp / (control_period_s * 1e9)) * control_period_s) == stamp


def decode_reading_part(part: str, raw: bytes, topic: str = contract.MEASURED_JOINT_STATE):
    """(stamp [ns], value, number of implausible values) of one reading message, checked
    against the contract (joint name, one entry each: decode_contract_message) with
    implausible values replaced by NaN (:func:`plausible`): (angle, velocity) for the joint
    state, the pressure [Pa] for a chamber.  CdrError when malformed."""
    if part == 'joint_state':
        msg = decode_contract_message(topic, raw)
        angle, velocity = msg.position[0], msg.velocity[0]
        value = (plausible('angle_rad', angle), plausible('velocity_rad_s', velocity))
        return msg.stamp_ns, value, _replaced((angle, velocity), value)
    msg = cdr.decode_fluid_pressure(raw)
    value = plausible('pressure_Pa', msg.fluid_pressure_Pa)
    return msg.stamp_ns, value, _replaced((msg.fluid_pressure_Pa,), (value,))


def _replaced(before, after) -> int:
    """How many values :func:`plausible` replaced (finite before, NaN after)."""
    return sum(1 for b, a in zip(before, after) if math.isfinite(b) and not math.isfinite(a))


def sample_of(time_s: float, parts: dict) -> SensorSample:
    angle, velocity = parts['joint_state']
    return SensorSample(time_s, angle, velocity, parts['chamber_1_pressure'], parts['chamber_2_pressure'])


def encode_command(time_s: float, command_V: float) -> bytes:
    return cdr.encode_joint_state(stamp_ns(time_s), contract.FRAME_ID, (contract.VALVE_JOINT,), effort=(command_V,))


def decode_command(raw: bytes) -> tuple[int, float]:
    """(stamp [ns], u [V]) of a valve command, checked against the contract (one entry,
    servo_valve, effort only); CdrError otherwise."""
    msg = decode_contract_message(contract.VALVE_COMMAND, raw)
    return msg.stamp_ns, msg.effort[0]


def encode_joint_position(time_s: float, position_rad: float, velocity_rad_s: float | None = None) -> bytes:
    """A one-joint (vane) JointState: the reference and the estimated angle."""
    velocity = () if velocity_rad_s is None else (velocity_rad_s,)
    return cdr.encode_joint_state(stamp_ns(time_s), contract.FRAME_ID, (contract.VANE_JOINT,), (position_rad,),
                                  velocity)


def decode_estimated_angle(raw: bytes) -> tuple[int, float, int]:
    """(stamp [ns], x_hat_1 [rad] (NaN when implausible), number of implausible values) of a
    /ehra/fdi/estimated_angle message, checked against the contract; CdrError otherwise."""
    msg = decode_contract_message(contract.ESTIMATED_ANGLE, raw)
    angle = plausible('angle_rad', msg.position[0])
    return msg.stamp_ns, angle, _replaced(msg.position, (angle,))


def decode_reference(raw: bytes) -> tuple[int, tuple[float, float], int]:
    """(stamp [ns], (q_d [rad], dq_d [rad/s]) (NaN when implausible), number of implausible
    values) of a /ehra/reference message, checked against the contract; CdrError otherwise."""
    msg = decode_contract_message(contract.REFERENCE, raw)
    value = (plausible('angle_rad', msg.position[0]), plausible('velocity_rad_s', msg.velocity[0]))
    return msg.stamp_ns, value, _replaced((msg.position[0], msg.velocity[0]), value)


def joint_state_shape(topic: str) -> tuple[str, tuple[int, int, int]]:
    """(joint name, lengths of position / velocity / effort) a JointState topic of the
    contract carries: one entry where its fields say so, none where they say '[] (empty)'."""
    fields = dict(contract.topic(topic).fields)
    joint = fields['name'].strip("[]'")
    return joint, tuple(0 if fields[f].startswith('[]') else 1 for f in ('position', 'velocity', 'effort'))


_JOINT_STATE_SHAPES = {t.name: joint_state_shape(t.name) for t in contract.TOPICS
                       if t.msgtype == 'sensor_msgs/msg/JointState'}


def decode_contract_message(topic: str, raw: bytes):
    """A message of a contract topic decoded and checked against its row of the table (the
    joint name and the number of entries of a JointState, the layout label and size of a
    Float64MultiArray, the byte layout of every type); CdrError when it does not match.
    Values are not judged here (NaN read-outs are legal samples).  Topics or types without a
    decoder (diagnostics) return None."""
    entry = contract.topic(topic)
    msgtype = entry.msgtype
    if msgtype == 'sensor_msgs/msg/JointState':
        msg = cdr.decode_joint_state(raw)
        joint, lengths = _JOINT_STATE_SHAPES[topic]
        got = (len(msg.position), len(msg.velocity), len(msg.effort))
        if msg.name != (joint,) or got != lengths:
            raise cdr.CdrError(f'joint state {list(msg.name)} with {got[0]}/{got[1]}/{got[2]} position/velocity/effort '
                               f"entries, expected ['{joint}'] with {lengths[0]}/{lengths[1]}/{lengths[2]}")
        return msg
    if msgtype == 'sensor_msgs/msg/FluidPressure':
        return cdr.decode_fluid_pressure(raw)
    if msgtype == 'std_msgs/msg/Float64MultiArray':
        return _LAYOUT_CODECS[topic].decode(raw)
    if msgtype == 'std_msgs/msg/Bool':
        return cdr.decode_bool(raw)
    if msgtype == 'std_msgs/msg/Float64':
        return cdr.decode_float64(raw)
    if msgtype == 'std_msgs/msg/String':
        return cdr.decode_string(raw)
    if msgtype == 'rosgraph_msgs/msg/Clock':
        return cdr.read_stamp_ns(raw)
    return None


class LayoutCodec:
    """A Float64MultiArray topic of the contract (labelled fields, sample time first)."""

    def __init__(self, topic: str):
        self.fields = contract.LAYOUTS[topic]
        self.label = ','.join(self.fields)
        self.encode = cdr.Float64ArrayEncoder(self.label, len(self.fields))

    def decode(self, raw: bytes) -> tuple:
        label, values = cdr.decode_float64_array(raw)
        if label != self.label or len(values) != len(self.fields):
            raise cdr.CdrError(f'layout {label!r} with {len(values)} values, expected {self.label!r}')
        return values


_LAYOUT_CODECS = {name: LayoutCodec(name) for name in contract.LAYOUTS}


class StepAssembler:
    """Pairs the parts of one step by stamp (rules in the module docstring)."""

    def __init__(self, parts: tuple[str, ...], max_pending: int = 64):
        self.parts = parts
        self.max_pending = max_pending
        self.pending: dict[int, dict] = {}
        self.last_completed_ns: int | None = None
        self.late = 0
        self.given_up = 0
        self.duplicates = 0

    def add(self, part: str, stamp: int, value):
        """The completed (stamp, {part: value}) if this part completes its step, else None."""
        if self.last_completed_ns is not None and stamp <= self.last_completed_ns:
            self.late += 1
            return None
        entry = self.pending.get(stamp)
        if entry is None:
            if len(self.pending) >= self.max_pending:
                del self.pending[min(self.pending)]
                self.given_up += 1
            entry = self.pending[stamp] = {}
        elif part in entry:
            self.duplicates += 1
            return None
        entry[part] = value
        if len(entry) < len(self.parts):
            return None
        del self.pending[stamp]
        older = [s for s in self.pending if s < stamp]
        for s in older:
            del self.pending[s]
        self.given_up += len(older)
        self.last_completed_ns = stamp
        return stamp, entry

    @property
    def dropped(self) -> int:
        return self.late + self.given_up + self.duplicates


class OrderedPairing:
    """The k-th message of a headerless topic with the k-th stamp of its companion (the
    contract's 'after:<topic>' rule: the FDI's flag after its estimated angle)."""

    def __init__(self, max_pending: int = 10000):
        self.stamps = collections.deque(maxlen=max_pending)
        self.values = collections.deque(maxlen=max_pending)

    def add_stamp(self, stamp: int, payload=None) -> list:
        self.stamps.append((stamp, payload))
        return self._pairs()

    def add_value(self, value) -> list:
        self.values.append(value)
        return self._pairs()

    def _pairs(self) -> list:
        pairs = []
        while self.stamps and self.values:
            (stamp, payload), value = self.stamps.popleft(), self.values.popleft()
            pairs.append((stamp, payload, value))
        return pairs


class LatencyStats(NamedTuple):
    count: int
    median_s: float
    p99_s: float
    max_s: float

    @staticmethod
    def of(latencies_s) -> 'LatencyStats':
        values = sorted(latencies_s)
        if not values:
            return LatencyStats(0, math.nan, math.nan, math.nan)
        n = len(values)
        return LatencyStats(n, values[n // 2], values[min(n - 1, math.ceil(0.99 * n) - 1)], values[-1])


class MessageTypeError(RuntimeError):
    """A message type name that is malformed or whose package is not importable here."""


def import_message_class(msgtype: str):
    """'std_msgs/msg/Float64' (or 'std_msgs/Float64') -> the generated Python class (imports the
    message package only: no rclpy)."""
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3:
        raise MessageTypeError(f'not a message type name: {msgtype!r}')
    package, interface, name = parts
    try:
        return getattr(importlib.import_module(f'{package}.{interface}'), name)
    except (ImportError, AttributeError) as exc:
        raise MessageTypeError(f'message type {msgtype} is not importable here: {exc}') from None
