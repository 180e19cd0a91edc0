"""The graph's contract: every topic with its type, producer, consumers, QoS, rate, stamp
rule and fields (with units), and the rig-wide parameters.  No ROS import.

This table is the one home of the contract: the nodes create their publishers and
subscriptions from it and compute the subscriber counts they wait for at start-up from
its consumer lists; the recorder, the bag analysis, the player and ``ehra topic`` read it;
the README's topic table is generated from it (``ehra contract --markdown``); a test
compares it with a live graph (names, types, publisher and subscriber counts).

Stamps.  Every per-step message whose type has a std_msgs/Header carries
``header.stamp`` = the sim time of the sample it belongs to (the sample's time, not the
time it was sent) and ``header.frame_id`` = :data:`FRAME_ID`.  Consumers pair the
messages of one step by that stamp (exact match).  The record-only vector topics
(std_msgs/Float64MultiArray, headerless) carry the sample time as their first field; the
FDI's headerless scalars (the fault flag and f_s_hat, std_msgs/Bool and Float64, as the
mission names them) are published right after the stamped estimated angle of the same
sample, one each per sample, so the k-th of them belongs to the k-th estimated angle
(reliable, ordered per topic).  The recorder logs every step message at its sample time
by these rules, so a bag's timeline is the simulation's.
"""
from __future__ import annotations

from dataclasses import dataclass

NAMESPACE = '/ehra'
#: header.frame_id of every stamped per-step message: the actuator's base frame.
FRAME_ID = 'ehra_actuator'
#: sensor_msgs/JointState entry of the vane (the actuator's one rotary joint).
VANE_JOINT = 'vane'
#: sensor_msgs/JointState entry of the servo-valve input on the command topic.
VALVE_JOINT = 'servo_valve'
CONTRACT_VERSION = 2

# --- stamp rules -----------------------------------------------------------------------
STAMP_HEADER = 'header'            # header.stamp
STAMP_FIRST_FIELD = 'first_field'  # Float64MultiArray: data[0] = sample time [s]
STAMP_CLOCK = 'clock'              # rosgraph_msgs/Clock: the clock itself
STAMP_NONE = 'none'                # events and latched info: logged at the latest /clock
# ('after:<topic>' = the k-th message belongs to the k-th message of <topic>)

# --- QoS profiles by name (ehra_ros.ros.qos builds the rclpy profiles) ---------------
QOS_STEP = 'step'          # reliable, volatile, keep-last 10000
QOS_LATCHED = 'latched'    # reliable, transient_local, keep-last 1 (readers: 100)
QOS_EVENTS = 'events'      # reliable, volatile, keep-last 50

SIMULATION_NODES = ('fault_injector', 'fdi', 'controller')
GRAPH_NODES = ('plant', *SIMULATION_NODES)
RECORDER = 'recorder'


@dataclass(frozen=True)
class Topic:
    """One topic of the graph.

    Attributes:
        name: fully qualified topic name.
        msgtype: ROS type, 'pkg/msg/Name'.
        producer: the node that publishes it (the only publisher on it).
        consumers: graph nodes that subscribe to it (the recorder is implied when
            recording).
        qos: one of the QOS_* names.
        rate: 'step' (exactly one message per control period), 'clock' (every clock_period_s),
            'latched' or 'event'.
        stamp: how a message's sample time is read (STAMP_* or 'after:<topic>').
        fields: (field, meaning with unit) in message order.
        description: one line.
    """
    name: str
    msgtype: str
    producer: str
    consumers: tuple[str, ...]
    qos: str
    rate: str
    stamp: str
    fields: tuple[tuple[str, str], ...]
    description: str
    consumed_by_all: bool = False   # /clock: every node with use_sim_time

    @property
    def is_step(self) -> bool:
        return self.rate == 'step'

    @property
    def stamped_after(self) -> str | None:
        return self.stamp[len('after:'):] if self.stamp.startswith('after:') else None


def _joint_state_fields(position: str, velocity: str = '', effort: str = '', joint: str = VANE_JOINT):
    result = [('header.stamp', 'sample time (sim) [s]'), ('header.frame_id', f"'{FRAME_ID}'"),
              ('name', f"['{joint}']"), ('position', position)]
    result.append(('velocity', velocity or '[] (empty)'))
    result.append(('effort', effort or '[] (empty)'))
    return tuple(result)


def _pressure_fields(chamber: int):
    return (('header.stamp', 'sample time (sim) [s]'), ('header.frame_id', f"'{FRAME_ID}'"),
            ('fluid_pressure', f'chamber {chamber} pressure [Pa]'),
            ('variance', 'variance of the reading noise [Pa^2] (0 when the run is noise-free)'))


ACTUATOR_FAULT_FIELDS = ('sample_time_s', 'leakage_coefficient_m4_sqrtN_s', 'disturbance_viscous_gain_per_s',
                         'disturbance_coulomb_rad_s2')
TRUTH_FAULT_FIELDS = ('sample_time_s', 'sensor_fault_rad', 'leakage_coefficient_m4_sqrtN_s', 'disturbance_rad_s2')
ISOLATION_FIELDS = ('sample_time_s', 'faulty_sensor', 'fault_onset_s')
CONTROLLER_STATE_FIELDS = ('sample_time_s', 'selected_angle_rad', 'reference_rad', 'disturbance_estimate_rad_s2',
                           'leakage_estimate_rad_s3', 'sensor_fault_flagged', 'input_valid')


def _array_fields(names):
    return (('layout.dim[0].label', f"'{','.join(names)}'"), ('data', ', '.join(names)))


def _sensor_topics(stage: str, producer: str, consumers: tuple[str, ...], meaning: str) -> list[Topic]:
    base = f'{NAMESPACE}/sensors/{stage}'
    return [
        Topic(f'{base}/joint_state', 'sensor_msgs/msg/JointState', producer, consumers, QOS_STEP, 'step',
              STAMP_HEADER, _joint_state_fields('[vane angle] [rad]', '[vane angular velocity] [rad/s]',
                                                '[hydraulic torque A (P1 - P2)] [N m]'),
              f'vane encoder and tachometer, {meaning}'),
        Topic(f'{base}/chamber_1_pressure', 'sensor_msgs/msg/FluidPressure', producer, consumers, QOS_STEP,
              'step', STAMP_HEADER, _pressure_fields(1), f'chamber 1 pressure transducer, {meaning}'),
        Topic(f'{base}/chamber_2_pressure', 'sensor_msgs/msg/FluidPressure', producer, consumers, QOS_STEP,
              'step', STAMP_HEADER, _pressure_fields(2), f'chamber 2 pressure transducer, {meaning}'),
    ]


_RAW = _sensor_topics('raw', 'plant', ('fault_injector',), 'true values')
_MEASURED = _sensor_topics('measured', 'fault_injector', ('fdi', 'controller'),
                           'with the sensor faults and noise applied (NaN read-outs; a dropout sample has '
                           'every reading NaN)')
RAW_JOINT_STATE, RAW_CHAMBER_1_PRESSURE, RAW_CHAMBER_2_PRESSURE = (t.name for t in _RAW)
MEASURED_JOINT_STATE, MEASURED_CHAMBER_1_PRESSURE, MEASURED_CHAMBER_2_PRESSURE = (t.name for t in _MEASURED)
RAW_SENSOR_TOPICS = tuple(t.name for t in _RAW)
MEASURED_SENSOR_TOPICS = tuple(t.name for t in _MEASURED)

CLOCK = '/clock'
DIAGNOSTICS = '/diagnostics'
#: /diagnostics status the plant publishes once at a run's end (level OK): the run's pace
#: and the command latency (sample published -> its command received at the plant), as
#: key/values `steps`, `wall_s`, `real_time_factor`, `mode`, `command_latency_count`,
#: `command_latency_median_us`, `..._p99_us`, `..._max_us`; `ehra analyze` reports it.
RUN_SUMMARY_STATUS = 'ehra/plant/run_summary'
REFERENCE = f'{NAMESPACE}/reference'
ACTUATOR_FAULTS = f'{NAMESPACE}/faults/actuator'
TRUTH_FAULTS = f'{NAMESPACE}/truth/faults'
ESTIMATED_ANGLE = f'{NAMESPACE}/fdi/estimated_angle'
FAULT_FLAG = f'{NAMESPACE}/fdi/fault_flag'
FAULT_ESTIMATE = f'{NAMESPACE}/fdi/fault_estimate'
VALVE_COMMAND = f'{NAMESPACE}/valve_command'
CONTROLLER_STATE = f'{NAMESPACE}/controller/state'
RUN_INFO = f'{NAMESPACE}/run_info'
SENSOR_ISOLATION = f'{NAMESPACE}/fdi/isolation'

TOPICS: tuple[Topic, ...] = (
    Topic(CLOCK, 'rosgraph_msgs/msg/Clock', 'plant', SIMULATION_NODES, QOS_STEP, 'clock', STAMP_CLOCK,
          (('clock', 'sim time of the current sample [s]'),),
          "the simulation clock (the plant owns it), every clock_period_s of sim time (plant parameter, "
          "10 ms) and at the run's end", consumed_by_all=True),
    *_RAW,
    Topic(REFERENCE, 'sensor_msgs/msg/JointState', 'plant', ('controller',), QOS_STEP, 'step', STAMP_HEADER,
          _joint_state_fields('[q_d] [rad]', '[dq_d/dt] [rad/s]'),
          "the scenario's reference trajectory at the sample time, published with the sample's readings "
          '(pair it by stamp)'),
    *_MEASURED,
    Topic(ACTUATOR_FAULTS, 'std_msgs/msg/Float64MultiArray', 'fault_injector', ('plant',), QOS_STEP, 'step',
          STAMP_FIRST_FIELD, _array_fields(ACTUATOR_FAULT_FIELDS),
          'actuator-side faults computed from the sample, held by the plant over the next period'),
    Topic(TRUTH_FAULTS, 'std_msgs/msg/Float64MultiArray', 'fault_injector', (), QOS_STEP, 'step',
          STAMP_FIRST_FIELD, _array_fields(TRUTH_FAULT_FIELDS),
          'ground truth of the faults (analysis only); sensor_fault_rad = measured - true angle without the '
          'run-wide noise'),
    Topic(ESTIMATED_ANGLE, 'sensor_msgs/msg/JointState', 'fdi', ('controller',), QOS_STEP, 'step', STAMP_HEADER,
          _joint_state_fields('[x_hat_1, the NUIO estimate of the vane angle] [rad]'),
          'the NUIO estimate of the vane angle (eq 13-14)'),
    Topic(FAULT_FLAG, 'std_msgs/msg/Bool', 'fdi', ('controller',), QOS_STEP, 'step', f'after:{ESTIMATED_ANGLE}',
          (('data', 'position-sensor fault detected: |f_s_hat| >= chi (eq 23) under the fdi flag_policy (latched '
                    'by default, hysteresis, or eq 23 literally each step)'),),
          'position-sensor fault flag, published right after the estimated angle of the same sample'),
    Topic(FAULT_ESTIMATE, 'std_msgs/msg/Float64', 'fdi', (), QOS_STEP, 'step', f'after:{ESTIMATED_ANGLE}',
          (('data', 'f_s_hat = x_hat_4 [rad]'),), 'position-sensor fault estimate, after the estimated angle'),
    Topic(VALVE_COMMAND, 'sensor_msgs/msg/JointState', 'controller', ('plant',), QOS_STEP, 'step', STAMP_HEADER,
          _joint_state_fields('[] (empty)', effort='[servo-valve input u] [V], saturated at +-10 V',
                              joint=VALVE_JOINT),
          'the valve command computed from the sample of the same stamp'),
    Topic(CONTROLLER_STATE, 'std_msgs/msg/Float64MultiArray', 'controller', (), QOS_STEP, 'step',
          STAMP_FIRST_FIELD, _array_fields(CONTROLLER_STATE_FIELDS),
          "the controller's internal signals (x_bar_1, q_d, d_hat, f_a_hat, flag, input valid)"),
    Topic(SENSOR_ISOLATION, 'std_msgs/msg/Float64MultiArray', 'controller', (), QOS_STEP, 'step',
          STAMP_FIRST_FIELD, _array_fields(ISOLATION_FIELDS),
          "which sensor is faulty and since when, by the controller's own FDI (isolating_ftc, model.isolation: "
          'it needs the applied valve command); faulty_sensor 0 none, 1 detected but not isolated, 2 position '
          'sensor, 3 velocity sensor (also while that channel reads NaN); fault_onset_s the onset estimate [s] '
          '(NaN: none); other controllers publish 0, NaN'),
    Topic(RUN_INFO, 'std_msgs/msg/String', '*', GRAPH_NODES, QOS_LATCHED, 'latched', STAMP_NONE,
          (('data', 'JSON announcement: required `node` (role), `name` (label), `contract_version`; '
                    'ours add their parameters, scenario, design report'),),
          "every node's start-up announcement (published once its publishers are matched; the join protocol); "
          "the plant waits for them, our other nodes read the plant's (its mode)"),
    Topic(DIAGNOSTICS, 'diagnostic_msgs/msg/DiagnosticArray', '*', (), QOS_EVENTS, 'event', STAMP_HEADER,
          (('header.stamp', 'sim time of the event [s]'),
           ('status', 'watchdog, end stops, controller input states, foreign publishers, the run summary')),
          'watchdog and end-stop events (plant), input validity (controller), a foreign publisher on a loop topic '
          f'(ERROR, any node), and at the run\'s end the plant\'s `{RUN_SUMMARY_STATUS}` (pace, command latency)'),
)

BY_NAME: dict[str, Topic] = {t.name: t for t in TOPICS}
STEP_TOPICS = tuple(t.name for t in TOPICS if t.is_step and t.name != CLOCK)
#: Float64MultiArray topics: their field names (the layout label).
LAYOUTS = {t.name: tuple(t.fields[1][1].split(', ')) for t in TOPICS if t.stamp == STAMP_FIRST_FIELD}


# --- what every subscription checks: physically plausible values ------------------------
#: |value| bound of each kind of signal on the loop topics, in the table's units.  A finite
#: value beyond it is no reading of this rig (a reading of 1e308 rad made the ABTSMC's
#: command NaN): its consumer handles it as a failed read-out (NaN, the NaN rules), counted.
PLAUSIBLE_ABS = {
    'angle_rad': 3.141592653589793,   # a vane turns less than half a revolution either way
    'velocity_rad_s': 1.0e3,          # ~200x what the valve can drive (k_t u_max sqrt(Ps) / A = 5 rad/s)
    'pressure_Pa': 1.0e8,             # 10x the supply pressure, either sign (a biased transducer)
}


def topic(name: str) -> Topic:
    return BY_NAME[name]


def published_by(node: str) -> tuple[Topic, ...]:
    return tuple(t for t in TOPICS if t.producer == node)


def subscribed_by(node: str) -> tuple[Topic, ...]:
    return tuple(t for t in TOPICS if node in t.consumers or (t.consumed_by_all and node != t.producer))


def subscriber_nodes(name: str, recording: bool, use_sim_time: bool = True) -> list[str]:
    """The subscriptions the producer of ``name`` waits for at start-up, as their nodes' names
    (one entry per subscription): its consumers (for /clock every graph node, the plant
    included, when they use sim time: rclpy's time source reads it) plus the recorder, which
    under sim time has two on /clock, its time source's and its recording one (counted once,
    the handshake was met before the recording one existed and the first /clock was lost)."""
    t = BY_NAME[name]
    if t.consumed_by_all:
        consumers = list(GRAPH_NODES) if use_sim_time else []
        recorder = [RECORDER, RECORDER] if use_sim_time else [RECORDER]
    else:
        consumers, recorder = list(t.consumers), [RECORDER]
    return consumers + (recorder if recording else [])


def subscriber_count(name: str, recording: bool, use_sim_time: bool = True) -> int:
    """How many subscriptions the producer of ``name`` waits for at start-up (subscriber_nodes)."""
    return len(subscriber_nodes(name, recording, use_sim_time))


def is_recorded(name: str) -> bool:
    """The recorder takes everything under /ehra plus /clock and /diagnostics."""
    return name == NAMESPACE or name.startswith(NAMESPACE + '/') or name in (CLOCK, DIAGNOSTICS)


# --- the join protocol: the announcement on RUN_INFO ------------------------------------
#: Roles a user's node may take instead of ours (`run_rig.sh --external ROLE`).
EXTERNAL_ROLES = ('controller', 'fdi')
#: Roles that announce themselves (the plant waits for SIMULATION_NODES).
ANNOUNCING_ROLES = GRAPH_NODES
#: The label our FDI announces (the controller announces its type: abtsmc, pidc, ...).
BUILT_IN_FDI_NAME = 'nuio'
#: A label: letters, digits, '_', '-', '.' (it names figure files and table rows).
NAME_PATTERN = r'^[A-Za-z0-9_.-]{1,40}$'

#: The announcement every node publishes once (latched) on RUN_INFO, as a JSON Schema
#: (draft 2020-12) document; :func:`validate_announcement` checks the same rules without a
#: jsonschema dependency.  Further fields are free (ours add their parameters).
ANNOUNCEMENT_SCHEMA = {
    '$schema': 'https://json-schema.org/draft/2020-12/schema',
    '$id': 'ehra_ros/run_info/announcement',
    'title': f'{RUN_INFO} announcement (std_msgs/String data, JSON object)',
    'type': 'object',
    'required': ['node', 'name', 'contract_version'],
    'properties': {
        'node': {'enum': list(ANNOUNCING_ROLES),
                 'description': 'the role the node plays in the graph (its outputs are those the contract '
                                'table lists for this producer)'},
        'name': {'type': 'string', 'pattern': NAME_PATTERN,
                 'description': "the label of the node's method in the analysis (e.g. 'my_pid'); ours: "
                                'the controller type, \'nuio\' for the FDI, the node name otherwise'},
        'contract_version': {'const': CONTRACT_VERSION,
                             'description': 'the contract the node was written against'},
        'rig': {'type': 'object', 'description': 'optional: the rig parameters the node runs with; '
                                                 'control_period_s, if given, must be the rig\'s',
                'properties': {'control_period_s': {'type': 'number', 'exclusiveMinimum': 0}}},
    },
}


def validate_announcement(info, control_period_s: float | None = None) -> list[str]:
    """What is wrong with an announcement (a parsed JSON value) by ANNOUNCEMENT_SCHEMA, one
    short text per problem; [] when it is valid.  With ``control_period_s``, an announced
    rig.control_period_s must equal it."""
    import re

    if not isinstance(info, dict):
        return [f'not a JSON object but {type(info).__name__}']
    errors = []
    for key in ANNOUNCEMENT_SCHEMA['required']:
        if key not in info:
            errors.append(f"missing field '{key}'")
    node = info.get('node')
    if 'node' in info and node not in ANNOUNCING_ROLES:
        errors.append(f"'node' is {node!r}, expected one of {', '.join(ANNOUNCING_ROLES)}")
    name = info.get('name')
    if 'name' in info and not (isinstance(name, str) and re.match(NAME_PATTERN, name)):
        errors.append(f"'name' is {name!r}, expected 1-40 characters of letters, digits, '_', '-', '.'")
    version = info.get('contract_version')
    if 'contract_version' in info and (type(version) is not int or version != CONTRACT_VERSION):
        errors.append(f"'contract_version' is {version!r}, this rig runs contract {CONTRACT_VERSION}")
    rig = info.get('rig')
    if rig is not None:
        period = rig.get('control_period_s') if isinstance(rig, dict) else None
        if not isinstance(rig, dict):
            errors.append("'rig' is not a JSON object")
        elif period is not None and (not isinstance(period, (int, float)) or isinstance(period, bool) or period <= 0):
            errors.append(f"'rig.control_period_s' is {period!r}, expected a positive number")
        elif period is not None and control_period_s is not None and abs(period - control_period_s) > 1e-12:
            errors.append(f"'rig.control_period_s' is {period!r} s, the rig runs at {control_period_s!r} s")
    return errors


def read_announcement(text: str, control_period_s: float | None = None) -> tuple[dict | None, list[str]]:
    """(the announcement as a dict or None when it is no JSON object, its problems) of a
    RUN_INFO message's text."""
    import json

    try:
        info = json.loads(text)
    except (ValueError, TypeError) as error:
        return None, [f'not JSON ({error})']
    errors = validate_announcement(info, control_period_s)
    return (info if isinstance(info, dict) else None), errors


def parse_run_info(text: str) -> dict | None:
    """A /ehra/run_info message as a dict with a string 'node' (bags of any version: the
    announcement's other required fields are not asked for), or None if it is not one."""
    info, _ = read_announcement(text)
    return info if info is not None and isinstance(info.get('node'), str) else None


def seconds_to_stamp(time_s: float) -> tuple[int, int]:
    """(sec, nanosec) of a sample time, as every node writes header.stamp and /clock."""
    return divmod(round(time_s * 1e9), 1_000_000_000)


README_START, README_END = '<!-- contract:start -->', '<!-- contract:end -->'
SCHEMA_START, SCHEMA_END = '<!-- announcement-schema:start -->', '<!-- announcement-schema:end -->'


def schema_markdown() -> str:
    """The README's announcement schema block."""
    import json

    return '```json\n' + json.dumps(ANNOUNCEMENT_SCHEMA, indent=2) + '\n```'


def markdown_table() -> str:
    """The README's topic table."""
    lines = ['| topic | type | producer → consumers | rate, stamp | fields |', '|---|---|---|---|---|']
    for t in TOPICS:
        consumers = 'all nodes' if t.consumed_by_all else (', '.join(t.consumers) or '(recorder)')
        producer = 'every node' if t.producer == '*' else t.producer
        stamp = {STAMP_HEADER: 'header.stamp', STAMP_FIRST_FIELD: 'data[0]', STAMP_CLOCK: 'clock',
                 STAMP_NONE: '-'}.get(t.stamp, f'order of {t.stamped_after}')
        fields = '; '.join(f'`{f}`: {meaning}' for f, meaning in t.fields if not f.startswith('header.'))
        lines.append(f'| `{t.name}` | {t.msgtype.replace("/msg/", "/")} | {producer} → {consumers} | '
                     f'{t.rate}, {stamp} | {t.description}. {fields} |')
    return '\n'.join(lines)


# --- rig-wide parameters (config/rig.yaml): declared by every graph node; defined once in
# the model's config loader, which reads the same file for the in-process runner.
from ..model import rig as _rig  # noqa: E402

RIG_PARAMETERS = _rig.RIG_PARAMETERS
