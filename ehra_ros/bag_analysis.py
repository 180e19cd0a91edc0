"""Reading recorded runs (rosbag2, MCAP) back into time series and metrics (no rclpy).

Bags are read with rosbags.  The step topics carry exactly one message per control step,
in step order, so the k-th message of each belongs to sample k; the layout topics also
carry the sample time as their first field, which is checked.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import topics
from .core.metrics import RunMetrics, compute_metrics


class BagError(RuntimeError):
    """A bag is missing, unreadable or lacks what the analysis needs."""


@dataclass
class RecordedRun:
    path: Path
    run_info: dict[str, dict]                    # node name -> its announced run info
    series: dict[str, np.ndarray]                # topic -> (messages x fields) or (messages,)
    counts: dict[str, int]
    closed: bool = True                          # writer finalised (False: recovered by reindex)
    notes: list[str] = field(default_factory=list)

    @property
    def scenario(self) -> dict:
        return self.run_info.get('fault_injector', {}).get('scenario', {})

    @property
    def controller_type(self) -> str:
        return self.run_info.get('controller', {}).get('controller', {}).get('controller_type', '?')

    @property
    def control_period_s(self) -> float:
        for info in self.run_info.values():
            if 'rig' in info:
                return float(info['rig']['control_period_s'])
        raise BagError(f'bag {self.path} holds no run info with the control period')


_SCALAR_TYPES = {'std_msgs/msg/Float64', 'std_msgs/msg/Bool'}


def read_bag(path: str | Path) -> RecordedRun:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if not path.exists():
        raise BagError(f'bag {path} does not exist')
    closed = (path / 'metadata.yaml').exists()
    if not closed:
        if not path.is_dir() or not any(path.glob('*.mcap')):
            raise BagError(f'{path} is not a bag (no metadata.yaml and no .mcap file)')
        raise BagError(f'bag {path} was not closed (no metadata.yaml): the recorder did not finish; '
                       f'run `ehra bag reindex {path}` to recover what was written')
    from .bag_tools import recovery_note

    recovered = recovery_note(path)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    values: dict[str, list] = {}
    run_info: dict[str, dict] = {}
    try:
        with Reader(path) as reader:
            for connection, _timestamp, raw in reader.messages():
                topic = connection.topic
                if topic == topics.RUN_INFO:
                    info = json.loads(typestore.deserialize_cdr(raw, connection.msgtype).data)
                    run_info[info.get('node', '?')] = info
                elif topic in topics.LAYOUTS:
                    values.setdefault(topic, []).append(_float64_array(raw, len(topics.LAYOUTS[topic]), typestore,
                                                                       connection.msgtype))
                elif connection.msgtype in _SCALAR_TYPES:
                    values.setdefault(topic, []).append(float(typestore.deserialize_cdr(raw, connection.msgtype).data))
                else:
                    values.setdefault(topic, []).append(None)
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 - rosbags raises several types for damaged bags
        raise BagError(f'bag {path} cannot be read: {exc}') from exc
    series = {t: np.array(v, dtype=float) for t, v in values.items() if v and v[0] is not None}
    counts = {t: len(v) for t, v in values.items()}
    run = RecordedRun(path, run_info, series, counts, closed=recovered is None)
    if recovered is not None:
        run.notes.append(f'bag was NOT closed cleanly: recovered by `ehra bag reindex` ({recovered})')
    return run


def _float64_array(raw: bytes, size: int, typestore, msgtype: str) -> np.ndarray:
    """The data of a Float64MultiArray: the fast path of topics.trailing_doubles, else rosbags."""
    values = topics.trailing_doubles(raw, size)
    if values is None:
        return np.asarray(typestore.deserialize_cdr(raw, msgtype).data, dtype=float)
    return np.array(values)


def run_metrics(run: RecordedRun) -> RunMetrics:
    """The paper's metrics of a recorded run (same function as the in-process runner)."""
    required = (topics.TRUTH_STATE, topics.TRUTH_FAULTS, topics.VALVE_COMMAND, topics.FAULT_FLAG,
                topics.FAULT_ESTIMATE)
    missing = [t for t in required if t not in run.series]
    if missing:
        raise BagError(f'bag {run.path} lacks topic(s) {", ".join(missing)}')
    n = min(len(run.series[t]) for t in required)
    if any(len(run.series[t]) != n for t in required):
        run.notes.append('step topics have unequal counts ' + ', '.join(
            f'{t}={len(run.series[t])}' for t in required) + f'; analysing the first {n} steps')
    expected = _expected_steps(run)
    if expected is not None and n < expected:
        run.notes.append(f'incomplete bag: only {n} of {expected} steps are complete (messages were lost '
                         f'while recording, or the run was cut short); metrics of the first {n}')
    truth = run.series[topics.TRUTH_STATE][:n]
    faults = run.series[topics.TRUTH_FAULTS][:n]
    if np.abs(truth[:, 0] - faults[:, 0]).max(initial=0.0) > 1e-9:
        raise BagError(f'bag {run.path}: truth topics are not aligned by sample time')
    onset = run.scenario.get('sensor_fault', {}).get('onset_s') if run.scenario.get('sensor_fault') else None
    return compute_metrics(
        time_s=truth[:, 0], true_angle_rad=truth[:, 1], reference_rad=truth[:, 5],
        command_V=run.series[topics.VALVE_COMMAND][:n], fault_flag=run.series[topics.FAULT_FLAG][:n] > 0.5,
        fault_estimate_rad=run.series[topics.FAULT_ESTIMATE][:n], true_sensor_fault_rad=faults[:, 1],
        sample_period_s=run.control_period_s, sensor_fault_onset_s=onset,
        scenario_name=str(run.scenario.get('name', '?')), controller=run.controller_type)


def _expected_steps(run: RecordedRun) -> int | None:
    """Steps the run was configured for (rig duration / control period), if the run info says."""
    for info in run.run_info.values():
        rig = info.get('rig', {})
        if rig.get('duration_s') and rig.get('control_period_s'):
            return round(float(rig['duration_s']) / float(rig['control_period_s']))
    return None


@dataclass
class StepSeries:
    """The recorded signals of a run, one entry per control step (for figures).

    Angles in rad, pressures in Pa, command in V; controller estimates as recorded
    (d_hat [rad/s^2], f_a_hat [rad/s^3]); ``None`` where the bag lacks the topic.
    """
    time_s: np.ndarray
    true_angle_rad: np.ndarray
    reference_rad: np.ndarray
    chamber_1_pressure_Pa: np.ndarray
    chamber_2_pressure_Pa: np.ndarray
    measured_angle_rad: np.ndarray | None
    command_V: np.ndarray | None
    fault_flag: np.ndarray | None
    estimated_angle_rad: np.ndarray | None
    fault_estimate_rad: np.ndarray | None
    true_sensor_fault_rad: np.ndarray | None
    leakage_coefficient_m4_sqrtN_s: np.ndarray | None
    true_disturbance_rad_s2: np.ndarray | None
    disturbance_estimate_rad_s2: np.ndarray | None
    leakage_estimate_rad_s3: np.ndarray | None


def step_series(run: RecordedRun) -> StepSeries:
    """The step topics of ``run`` cut to their common length (truth state is required)."""
    if topics.TRUTH_STATE not in run.series:
        raise BagError(f'bag {run.path} lacks topic {topics.TRUTH_STATE}')
    present = [t for t in topics.STEP_TOPICS if t in run.series]
    n = min(len(run.series[t]) for t in present)
    truth = run.series[topics.TRUTH_STATE][:n]

    def column(topic, index=None):
        if topic not in run.series:
            return None
        values = run.series[topic][:n]
        return values if index is None else values[:, index]

    return StepSeries(
        time_s=truth[:, 0], true_angle_rad=truth[:, 1], reference_rad=truth[:, 5],
        chamber_1_pressure_Pa=truth[:, 3], chamber_2_pressure_Pa=truth[:, 4],
        measured_angle_rad=column(topics.MEASURED_SENSORS, 1), command_V=column(topics.VALVE_COMMAND),
        fault_flag=None if topics.FAULT_FLAG not in run.series else column(topics.FAULT_FLAG) > 0.5,
        estimated_angle_rad=column(topics.ESTIMATED_ANGLE), fault_estimate_rad=column(topics.FAULT_ESTIMATE),
        true_sensor_fault_rad=column(topics.TRUTH_FAULTS, 1),
        leakage_coefficient_m4_sqrtN_s=column(topics.TRUTH_FAULTS, 2),
        true_disturbance_rad_s2=column(topics.TRUTH_FAULTS, 3),
        disturbance_estimate_rad_s2=column(topics.CONTROLLER_STATE, 3),
        leakage_estimate_rad_s3=column(topics.CONTROLLER_STATE, 4))


def fault_onsets_s(run: RecordedRun) -> dict[str, float]:
    """Onset time [s] of each fault the run's scenario injects ('sensor_fault', 'leakage', ...)."""
    return {name: float(spec['onset_s']) for name, spec in run.scenario.items()
            if isinstance(spec, dict) and 'onset_s' in spec}


def detection_threshold_deg(run: RecordedRun) -> float | None:
    """chi of eq 23 [deg] as the recorded fdi node announced it."""
    value = run.run_info.get('fdi', {}).get('fdi', {}).get('threshold_deg')
    return None if value is None else float(value)
