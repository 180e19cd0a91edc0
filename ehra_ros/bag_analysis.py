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
    closed: bool = True                          # metadata.yaml present (writer finalised)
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
        raise BagError(f'bag {path} was not closed (no metadata.yaml): the recorder did not finish; '
                       f'run `ehra bag reindex {path}` to recover what was written')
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
    return RecordedRun(path, run_info, series, counts, closed)


def _float64_array(raw: bytes, size: int, typestore, msgtype: str) -> np.ndarray:
    """The data of a little-endian CDR Float64MultiArray: its last ``size`` doubles."""
    if raw[1] == 1 and len(raw) >= 8 * size + 8:  # CDR_LE; data is the message's final field
        return np.frombuffer(raw, dtype='<f8', count=size, offset=len(raw) - 8 * size)
    return np.asarray(typestore.deserialize_cdr(raw, msgtype).data, dtype=float)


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
