"""Bags with known content, written with the rosbags Writer (MCAP, rosbag2 v9) in contract 2 (the
messages built with rosbags' own typestore, independent of ehra_ros.ros.cdr)."""
from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from ehra_ros.ros import contract
from ehra_ros.offline import bag_analysis
from ehra_ros.offline.bag_analysis import CONTRACT_VERSION_KEY
from ehra_ros.model.parameters import DEG, PlantParameters

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_INFINITE = QosTime(9223372036, 854775807)


def qos(latched: bool = False) -> Qos:
    return Qos(history=QosHistory.KEEP_LAST, depth=1 if latched else 1000, reliability=QosReliability.RELIABLE,
               durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               deadline=_INFINITE, lifespan=_INFINITE, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=_INFINITE, avoid_ros_namespace_conventions=False)


class BagBuilder:
    """Adds connections on first use and writes CDR messages stamped with the given ns."""

    def __init__(self, path: Path, drop=()):
        self.drop = set(drop)
        self.writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.set_custom_data(CONTRACT_VERSION_KEY, str(contract.CONTRACT_VERSION))
        self.writer.open()
        self.connections = {}

    def write(self, topic: str, msgtype: str, message, stamp_ns: int, latched: bool = False) -> None:
        if (topic, round(stamp_ns / (PERIOD_S * 1e9))) in self.drop:
            return
        if topic not in self.connections:
            msgdef, _ = TYPESTORE.generate_msgdef(msgtype, ros_version=2)
            self.connections[topic] = self.writer.add_connection(
                topic, msgtype, msgdef=msgdef, rihs01=TYPESTORE.hash_rihs01(msgtype), serialization_format='cdr',
                offered_qos_profiles=[qos(latched)])
        self.writer.write(self.connections[topic], stamp_ns, TYPESTORE.serialize_cdr(message, msgtype))

    def close(self) -> None:
        self.writer.close()


def float64(value: float):
    return TYPESTORE.types['std_msgs/msg/Float64'](data=float(value))


def boolean(value: bool):
    return TYPESTORE.types['std_msgs/msg/Bool'](data=bool(value))


def string(text: str):
    return TYPESTORE.types['std_msgs/msg/String'](data=text)


def clock(time_s: float):
    sec = int(time_s)
    stamp = TYPESTORE.types['builtin_interfaces/msg/Time'](sec=sec, nanosec=int(round((time_s - sec) * 1e9)))
    return TYPESTORE.types['rosgraph_msgs/msg/Clock'](clock=stamp)


def header(time_s: float):
    sec, nanosec = contract.seconds_to_stamp(time_s)
    stamp = TYPESTORE.types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec)
    return TYPESTORE.types['std_msgs/msg/Header'](stamp=stamp, frame_id=contract.FRAME_ID)


def joint_state(time_s: float, joint: str, position=(), velocity=(), effort=()):
    def array(values):
        return np.asarray(values, dtype=np.float64)
    return TYPESTORE.types['sensor_msgs/msg/JointState'](header=header(time_s), name=[joint], position=array(position),
                                                         velocity=array(velocity), effort=array(effort))


def fluid_pressure(time_s: float, pressure_Pa: float):
    return TYPESTORE.types['sensor_msgs/msg/FluidPressure'](header=header(time_s), fluid_pressure=pressure_Pa,
                                                            variance=0.0)


def write_readings(bag, names, t: float, angle: float, velocity: float, p1: float, p2: float, stamp: int) -> None:
    area = PlantParameters().displacement_m3_rad
    bag.write(names[0], 'sensor_msgs/msg/JointState',
              joint_state(t, contract.VANE_JOINT, [angle], [velocity], [area * (p1 - p2)]), stamp)
    bag.write(names[1], 'sensor_msgs/msg/FluidPressure', fluid_pressure(t, p1), stamp)
    bag.write(names[2], 'sensor_msgs/msg/FluidPressure', fluid_pressure(t, p2), stamp)


def float64_array(values, labels):
    types = TYPESTORE.types
    dim = types['std_msgs/msg/MultiArrayDimension'](label=','.join(labels), size=len(labels), stride=len(labels))
    layout = types['std_msgs/msg/MultiArrayLayout'](dim=[dim], data_offset=0)
    return types['std_msgs/msg/Float64MultiArray'](layout=layout, data=np.asarray(values, dtype=np.float64))


# The known run: T = 10 ms, 300 steps (3 s), case 2, sensor fault from 1 s.
PERIOD_S = 0.01
STEPS = 300
ONSET_S = 1.0
# True angle - reference: a repeating 3-sample pattern whose RMS, mean |e| and max |e| all differ,
# so a metric computed the wrong way (mean, max, abs-mean) cannot pass as the L2.
ERROR_PATTERN_DEG = (0.5, 1.0, -2.0)
L2_ERROR_DEG = float(np.sqrt(np.mean(np.square(ERROR_PATTERN_DEG))))        # sqrt(1.75) = 1.3229
MAX_ABS_ERROR_DEG = float(np.max(np.abs(ERROR_PATTERN_DEG)))
IAE_DEG_S = float(np.mean(np.abs(ERROR_PATTERN_DEG))) * STEPS * PERIOD_S      # STEPS is a multiple of 3
ESTIMATE_OFFSET_DEG = 0.5             # f_s_hat - f_s after the onset, constant
FALSE_ALARM_SAMPLES = (10, 11, 12, 40)  # flag true before the onset: 2 rising edges
DETECTION_SAMPLE = 150                # flag true from t = 1.5 s on
MAX_COMMAND_V = 3.0
LOAD_PRESSURE_PA = 2.0e6
LEAKAGE_COEFFICIENT = 4.5e-10


def known_signals(step: int) -> dict:
    t = step * PERIOD_S
    reference = 10 * DEG * np.sin(t)
    true_fault = (t - ONSET_S) * 5 * DEG if t >= ONSET_S else 0.0
    flagged = step in FALSE_ALARM_SAMPLES or step >= DETECTION_SAMPLE
    return {
        't': t, 'reference': reference, 'angle': reference + ERROR_PATTERN_DEG[step % 3] * DEG, 'fault': true_fault,
        'estimate': true_fault + (ESTIMATE_OFFSET_DEG * DEG if t >= ONSET_S else 0.0), 'flag': flagged,
        'command': MAX_COMMAND_V * np.cos(2 * np.pi * t / 3.0),  # |u| = 3 V exactly at t = 0
        'p1': 5.0e6 + 0.5 * LOAD_PRESSURE_PA, 'p2': 5.0e6 - 0.5 * LOAD_PRESSURE_PA,
        'leakage': LEAKAGE_COEFFICIENT if t >= 2.0 else 0.0, 'disturbance': 1.5 if t >= 0.5 else 0.0,
        'd_hat': 1.4 if t >= 0.6 else 0.0, 'fa_hat': -100.0 if t >= 2.1 else 0.0,
    }


def write_known_run(path: Path, controller: str = 'pidc', scenario: str = 'case2', drop=(),
                    external: dict | None = None, plant: PlantParameters | None = None,
                    rogue_command_steps=(), rogue_as_recorded: tuple | None = None,
                    scenario_file: str | None = None) -> Path:
    """A bag as our recorder writes it, with the signals of ``known_signals``; ``drop``: (topic, step)
    pairs whose message is left out (a message the recorder lost); ``external``: role -> name of a
    user's node whose bare announcement (the join protocol's fields only) replaces ours; ``plant``: the
    plant parameters announced; ``rogue_command_steps``: steps at which a foreign /rogue also sent a
    0 V valve command, recorded just before the controller's (and the topic marked foreign);
    ``rogue_as_recorded`` = (unattributed steps, copied steps): a /rogue's 10 V commands with the
    marks our recorder writes (ehra_ros.ros.attribution): at the first steps the controller's
    command came for the even ones only (an overloaded run) and every command is copied to
    /ehra/valve_command/unattributed; at the second the rogue's is copied to .../foreign;
    ``scenario_file``: the announced rig.scenario_file (default ``<scenario>.yaml``)."""
    bag = BagBuilder(path, drop)
    rogue_command_steps = set(rogue_command_steps)
    unattributed_steps, copied_steps = (set(steps) for steps in (rogue_as_recorded or ((), ())))
    if rogue_as_recorded:
        bag.writer.set_custom_data(bag_analysis.FOREIGN_COPIES_KEY, json.dumps(
            {contract.VALVE_COMMAND: bag_analysis.foreign_copy_topic(contract.VALVE_COMMAND)}))
        bag.writer.set_custom_data(bag_analysis.UNATTRIBUTED_COPIES_KEY, json.dumps(
            {contract.VALVE_COMMAND: bag_analysis.unattributed_copy_topic(contract.VALVE_COMMAND)}))
    if rogue_command_steps or rogue_as_recorded:
        bag.writer.set_custom_data('ehra.foreign_publishers', json.dumps({contract.VALVE_COMMAND: ['/controller',
                                                                                                  '/rogue']}))
    rig = {'control_period_s': PERIOD_S, 'scenario_file': scenario_file or f'{scenario}.yaml', 'duration_s': STEPS * PERIOD_S,
           'recording': True}
    infos = [
        {'node': 'fault_injector', 'rig': rig, 'scenario': {
            'name': scenario, 'duration_s': STEPS * PERIOD_S,
            'sensor_fault': {'onset_s': ONSET_S, 'decay_rate_per_s': 1.0},
            'disturbance': {'onset_s': 0.5}, 'leakage': {'onset_s': 2.0}}},
        {'node': 'controller', 'rig': rig, 'controller': {'controller_type': controller}},
        {'node': 'fdi', 'rig': rig, 'fdi': {'threshold_deg': 5.0}},
        {'node': 'plant', 'rig': rig, 'plant': asdict(plant or PlantParameters())},
    ]
    for role, name in (external or {}).items():
        infos = [info for info in infos if info['node'] != role]
        infos.append({'node': role, 'name': name, 'contract_version': contract.CONTRACT_VERSION,
                      'rig': {'control_period_s': PERIOD_S}})
    for info in infos:
        bag.write(contract.RUN_INFO, 'std_msgs/msg/String', string(json.dumps(info)), 0, latched=True)
    for k in range(STEPS):
        s = known_signals(k)
        if controller != 'abtsmc':  # only the ABTSMC estimates d and f_a
            s['d_hat'] = s['fa_hat'] = 0.0
        stamp = int(round(s['t'] * 1e9))
        bag.write(contract.CLOCK, 'rosgraph_msgs/msg/Clock', clock(s['t']), stamp)
        write_readings(bag, contract.RAW_SENSOR_TOPICS, s['t'], s['angle'], 0.0, s['p1'], s['p2'], stamp)
        bag.write(contract.REFERENCE, 'sensor_msgs/msg/JointState',
                  joint_state(s['t'], contract.VANE_JOINT, [s['reference']], [0.0]), stamp)
        write_readings(bag, contract.MEASURED_SENSOR_TOPICS, s['t'], s['angle'] + s['fault'], 0.0, s['p1'], s['p2'],
                       stamp)
        bag.write(contract.ESTIMATED_ANGLE, 'sensor_msgs/msg/JointState',
                  joint_state(s['t'], contract.VANE_JOINT, [s['angle'] + s['fault'] - s['estimate']]), stamp)
        bag.write(contract.FAULT_ESTIMATE, 'std_msgs/msg/Float64', float64(s['estimate']), stamp)
        bag.write(contract.FAULT_FLAG, 'std_msgs/msg/Bool', boolean(s['flag']), stamp)
        bag.write(contract.TRUTH_FAULTS, 'std_msgs/msg/Float64MultiArray',
                  float64_array([s['t'], s['fault'], s['leakage'], s['disturbance']], contract.TRUTH_FAULT_FIELDS),
                  stamp)
        if k in rogue_command_steps:
            bag.write(contract.VALVE_COMMAND, 'sensor_msgs/msg/JointState',
                      joint_state(s['t'], contract.VALVE_JOINT, effort=[0.0]), stamp)
        commands = [joint_state(s['t'], contract.VALVE_JOINT, effort=[s['command']])]
        if k in unattributed_steps or k in copied_steps:
            rogue = joint_state(s['t'], contract.VALVE_JOINT, effort=[10.0])
            commands = [rogue] + (commands if k % 2 == 0 or k in copied_steps else [])
            for copied, aside in ((unattributed_steps, bag_analysis.unattributed_copy_topic),
                                  (copied_steps, bag_analysis.foreign_copy_topic)):
                if k in copied:
                    for command in (commands if aside is bag_analysis.unattributed_copy_topic else [rogue]):
                        bag.write(aside(contract.VALVE_COMMAND), 'sensor_msgs/msg/JointState', command, stamp)
        for command in commands:
            bag.write(contract.VALVE_COMMAND, 'sensor_msgs/msg/JointState', command, stamp)
        bag.write(contract.CONTROLLER_STATE, 'std_msgs/msg/Float64MultiArray',
                  float64_array([s['t'], s['angle'], s['reference'], s['d_hat'], s['fa_hat'], float(s['flag']), 1.0],
                                contract.CONTROLLER_STATE_FIELDS), stamp)
    bag.write(contract.CLOCK, 'rosgraph_msgs/msg/Clock', clock(STEPS * PERIOD_S), int(round(STEPS * PERIOD_S * 1e9)))
    bag.close()
    return path


def write_timing_bag(path: Path, period_s: float = 0.01, count: int = 101) -> Path:
    """/clock and two Float64 topics (/ehra/test/a = index, /ehra/test/c = -index) every period_s, from t = 0,
    and one latched /ehra/run_info at 0."""
    bag = BagBuilder(path)
    bag.write(contract.RUN_INFO, 'std_msgs/msg/String', string(json.dumps({'node': 'timing'})), 0, latched=True)
    for k in range(count):
        t = k * period_s
        stamp = int(round(t * 1e9))
        bag.write(contract.CLOCK, 'rosgraph_msgs/msg/Clock', clock(t), stamp)
        bag.write('/ehra/test/a', 'std_msgs/msg/Float64', float64(k), stamp)
        bag.write('/ehra/test/c', 'std_msgs/msg/Float64', float64(-k), stamp)
    bag.close()
    return path
