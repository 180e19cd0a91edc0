"""Reading recorded runs (rosbag2, MCAP) back into step-indexed signals and metrics (no rclpy).

Bags are read with rosbags and decoded with ehra_ros.ros.cdr.  Every step signal becomes an
array indexed by the control step k (NaN where the bag has no message for that step):

* contract 2 (ehra_ros.ros.contract; the recorder writes custom data ``ehra.contract_version``):
  a message's step comes from its sample time (header stamp, the Float64MultiArray's
  first field, or for the FDI's headerless flag and f_s_hat the log time, which the
  recorder set to the stamp of their estimated angle), k = round(t / T); the three reading
  messages of a sample are joined by that stamp;
* contract 1 (bags recorded before it, ehra_ros.ros.contract_v1) and any topic recorded in its
  contract-1 type: the k-th message of a step topic is step k.

A message that does not decode is skipped and counted (``RecordedRun.notes``).
"""
from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..ros import cdr, contract, contract_v1
from ..model.metrics import RunMetrics, compute_metrics

# Step signals (keys of RecordedRun.series): arrays indexed by the control step.
TRUTH = 'truth'                    # (k, 6): t, angle, velocity, P1, P2, reference [s, rad, rad/s, Pa, Pa, rad]
MEASURED = 'measured'              # (k, 5): t, angle, velocity, P1, P2 as the FDI and controller got them
COMMAND = 'command_V'              # (k,)
ESTIMATED_ANGLE = 'estimated_angle_rad'
FAULT_FLAG = 'fault_flag'          # (k,) 1.0 / 0.0
FAULT_ESTIMATE = 'fault_estimate_rad'
TRUTH_FAULTS = 'truth_faults'      # (k, 4) contract.TRUTH_FAULT_FIELDS
CONTROLLER_STATE = 'controller_state'  # (k, 7) contract.CONTROLLER_STATE_FIELDS
ACTUATOR_FAULTS = 'actuator_faults'    # (k, 4) contract.ACTUATOR_FAULT_FIELDS
SENSOR_ISOLATION = 'sensor_isolation'  # (k, 3) contract.ISOLATION_FIELDS (bags since issue 15)
STEP_SIGNALS = (TRUTH, MEASURED, COMMAND, ESTIMATED_ANGLE, FAULT_FLAG, FAULT_ESTIMATE, TRUTH_FAULTS,
                CONTROLLER_STATE, ACTUATOR_FAULTS, SENSOR_ISOLATION)

CONTRACT_VERSION_KEY = 'ehra.contract_version'
#: A sample stamp more than this fraction of the control period off k T is no sample time.
GRID_TOLERANCE = 0.01


class BagError(RuntimeError):
    """A bag is missing, unreadable or lacks what the analysis needs."""


@dataclass
class RecordedRun:
    path: Path
    run_info: dict[str, dict]                    # node name -> its announced run info
    series: dict[str, np.ndarray]                # step signal -> (steps x fields) or (steps,)
    counts: dict[str, int]                       # topic -> messages
    closed: bool = True                          # writer finalised (False: recovered by reindex)
    notes: list[str] = field(default_factory=list)
    contract_version: int = 1
    log_time_offsets_ns: dict[str, int] = field(default_factory=dict)  # topic -> max |log time - sample time|
    present: dict[str, np.ndarray] = field(default_factory=dict)  # scalar step signal -> steps with a message
    foreign_publishers: dict[str, list] = field(default_factory=dict)  # loop topic -> its publishers (several)
    run_summary: dict[str, str] | None = None    # the plant's contract.RUN_SUMMARY_STATUS key/values (None: bags before it)

    @property
    def command_latency_us(self) -> dict[str, float] | None:
        """The plant's command latency (sample published -> its command received at the plant)
        as {'count', 'median', 'p99', 'max'} [us], from the run summary; None without one."""
        summary = self.run_summary
        try:
            count = int(summary['command_latency_count'])
            figures = {name: float(summary[f'command_latency_{name}_us']) for name in ('median', 'p99', 'max')}
        except (TypeError, KeyError, ValueError):
            return None
        return dict(count=count, **figures) if count > 0 else None

    @property
    def scenario(self) -> dict:
        return self.run_info.get('fault_injector', {}).get('scenario', {})

    @property
    def controller_name(self) -> str:
        """The controller's announced name (ours: its type); bags before the join protocol:
        the type from its parameters."""
        info = self.run_info.get('controller', {})
        return str(info.get('name') or info.get('controller', {}).get('controller_type', '?'))

    @property
    def fdi_name(self) -> str:
        """The FDI's announced name (ours: 'nuio', also for bags before the join protocol)."""
        info = self.run_info.get('fdi', {})
        return str(info.get('name') or contract.BUILT_IN_FDI_NAME)

    def is_external(self, role: str) -> bool:
        """True when the node of ``role`` was not one of ours (it announced no parameters of ours)."""
        info = self.run_info.get(role)
        return info is not None and role not in info

    @property
    def controller_type(self) -> str:
        """The run's label: the controller's name, '+<fdi name>' when the FDI is not ours."""
        fdi = self.fdi_name
        return self.controller_name + ('' if fdi == contract.BUILT_IN_FDI_NAME else f'+{fdi}')

    @property
    def control_period_s(self) -> float:
        return _control_period_s(self.run_info, self.path)


def _control_period_s(run_info: dict, path) -> float:
    for info in run_info.values():
        rig = info.get('rig')
        if isinstance(rig, dict) and 'control_period_s' in rig:
            return float(rig['control_period_s'])
    raise BagError(f'bag {path} holds no run info with the control period')


class _TopicData:
    """The decoded messages of one topic: (step key, values) in bag order."""

    def __init__(self, msgtype: str):
        self.msgtype = msgtype
        self.keys: list = []      # sample stamp [ns] (by-stamp topics) or None (by order)
        self.values: list = []


def _decoder(topic: str, msgtype: str, version: int):
    """raw, log time -> (sample stamp ns or None, values) for a step topic, or None if not one."""
    entry = contract.BY_NAME.get(topic)
    by_stamp = version >= 2 and entry is not None and entry.msgtype == msgtype
    if msgtype == 'sensor_msgs/msg/JointState':
        joint = contract.VALVE_JOINT if topic == contract.VALVE_COMMAND else contract.VANE_JOINT

        def joint_state(raw, _log):
            msg = cdr.decode_joint_state(raw)
            return msg.stamp_ns, (msg.value(joint, 'position'), msg.value(joint, 'velocity'),
                                  msg.value(joint, 'effort'))
        return joint_state
    if msgtype == 'sensor_msgs/msg/FluidPressure':
        def pressure(raw, _log):
            msg = cdr.decode_fluid_pressure(raw)
            return msg.stamp_ns, (msg.fluid_pressure_Pa,)
        return pressure
    if msgtype == 'std_msgs/msg/Float64MultiArray' and (topic in contract.LAYOUTS or topic in contract_v1.LAYOUTS):
        size = len(contract.LAYOUTS.get(topic) or contract_v1.LAYOUTS[topic])

        def array(raw, _log):
            _, values = cdr.decode_float64_array(raw)
            if len(values) != size:
                raise cdr.CdrError(f'{len(values)} values, expected {size}')
            return (round(values[0] * 1e9) if by_stamp else None), values
        return array
    if msgtype in ('std_msgs/msg/Float64', 'std_msgs/msg/Bool') and (entry is not None and entry.is_step):
        decode = cdr.decode_float64 if msgtype.endswith('Float64') else cdr.decode_bool
        return lambda raw, log: ((log if by_stamp else None), (float(decode(raw)),))
    return None


def read_bag(path: str | Path) -> RecordedRun:
    from rosbags.rosbag2 import Reader

    from .bag_tools import RECOVERED_KEY, BagToolError, check_bag_directory, custom_data, one_line, read_metadata

    try:
        path = check_bag_directory(path)
    except BagToolError as exc:
        raise BagError(str(exc)) from None
    closed = (path / 'metadata.yaml').exists()
    if not closed:
        if not any(path.glob('*.mcap')):
            raise BagError(f'{path} is not a bag (no metadata.yaml and no .mcap file)')
        raise BagError(f'bag {path} was not closed (no metadata.yaml): the recorder did not finish; '
                       f'run `ehra bag reindex {path}` to recover what was written')
    try:
        custom = custom_data(read_metadata(path))
    except BagToolError as exc:
        raise BagError(str(exc)) from None
    recovered = custom.get(RECOVERED_KEY)
    version = _contract_version(custom)
    foreign = _foreign_publishers(custom)
    copies = _copies(custom, FOREIGN_COPIES_KEY)
    unattributed_copies = _copies(custom, UNATTRIBUTED_COPIES_KEY)
    attributed: dict[str, int] = {}   # loop topic -> its samples left out as a foreign publisher's
    unattributed: dict[str, int] = {}   # loop topic -> its samples left out as not attributable
    run_info: dict[str, dict] = {}
    data: dict[str, _TopicData] = {}
    counts: dict[str, int] = {}
    skipped: dict[str, int] = {}
    offsets: dict[str, int] = {}
    conflicting: dict[str, list] = {}   # role -> names of the announcements after its first
    run_summary = None
    try:
        with Reader(path) as reader:
            decoders = {c.id: _decoder(c.topic, c.msgtype, version) for c in reader.connections}
            copy_topics = {copy: topic for topic, copy in copies.items()}
            unattributed_topics = {copy: topic for topic, copy in unattributed_copies.items()}
            left_out = ((_copied_samples(reader, copy_topics), attributed),   # a foreign publisher's
                        (_copied_samples(reader, unattributed_topics), unattributed))   # anyone's
            for connection, timestamp, raw in reader.messages():
                topic = connection.topic
                counts[topic] = counts.get(topic, 0) + 1
                if topic in copy_topics or topic in unattributed_topics:
                    continue
                if _left_out(topic, bytes(raw), left_out):
                    continue
                try:
                    if topic == contract.DIAGNOSTICS:
                        if run_summary is None:   # the plant publishes one, at the run's end
                            run_summary = _run_summary(raw, connection.msgtype)
                        continue
                    if topic == contract.RUN_INFO:
                        info = contract.parse_run_info(cdr.decode_string(raw))
                        if info is None or run_info_problem(info):
                            raise ValueError('not a run info announcement')
                        if info['node'] == contract.RECORDER:
                            continue   # the recorder's readiness (start-up), no run info of the graph
                        first = run_info.setdefault(info['node'], info)
                        if first != info:   # a second announcement of a role: one of them is not ours
                            conflicting.setdefault(info['node'], []).append(_announced_label(info))
                        continue
                    decode = decoders[connection.id]
                    if decode is None:
                        continue
                    key, values = decode(raw, timestamp)
                except (cdr.CdrError, ValueError, AttributeError):
                    skipped[topic] = skipped.get(topic, 0) + 1
                    continue
                entry = data.get(topic)
                if entry is None:
                    entry = data[topic] = _TopicData(connection.msgtype)
                entry.keys.append(key)
                entry.values.append(values)
                if key is not None:
                    offsets[topic] = max(offsets.get(topic, 0), abs(timestamp - key))
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 - rosbags raises several types for damaged bags
        raise BagError(f'bag {path} cannot be read: {one_line(exc)}') from exc
    run = RecordedRun(path, run_info, {}, counts, closed=recovered is None, contract_version=version,
                      log_time_offsets_ns=offsets, run_summary=run_summary)
    if recovered is not None:
        run.notes.append(f'bag was NOT closed cleanly: recovered by `ehra bag reindex` ({recovered})')
    for role, names in sorted(conflicting.items()):
        run.notes.append(f'FOREIGN run info: {len(names) + 1} different announcements of the {role} '
                         f"('{_announced_label(run_info[role])}', then {', '.join(repr(n) for n in names)}): the "
                         'analysis uses the first')
    if foreign:
        run.notes.append('FOREIGN publishers were on the loop topics (the bag holds their messages too; the graph\'s '
                         'nodes drop them): ' + '; '.join(f'{t}: {", ".join(n)}' for t, n in sorted(foreign.items())))
        run.foreign_publishers = foreign
    if attributed:
        run.notes.append('foreign samples left out of the analysis (the recorder copied them by publisher GID): '
                         + ', '.join(f'{t}: {n}' for t, n in sorted(attributed.items())))
    if unattributed:
        run.notes.append('samples left out of the analysis because the recorder could not attribute them (taken '
                         'after a second publisher came, before it could tell them apart by GID): '
                         + ', '.join(f'{t}: {n}' for t, n in sorted(unattributed.items())))
    if data:
        period_s = _control_period_s(run_info, path) if run_info else None
        run.series, run.present, out_of_run, ambiguous = _step_signals(data, period_s, _step_limit(run_info, data),
                                                                       frozenset(foreign))
        for topic, count in out_of_run.items():
            skipped[topic] = skipped.get(topic, 0) + count
        if ambiguous:
            run.notes.append('steps left out (NaN) because a topic with FOREIGN publishers had several messages for '
                             'them, and the bag cannot tell the graph\'s own: ' + ', '.join(
                                 f'{t}: {n}' for t, n in sorted(ambiguous.items())))
    if skipped:
        run.notes.insert(0, 'malformed messages skipped: ' + ', '.join(
            f'{t}: {n}' for t, n in sorted(skipped.items())))
    return run


_TYPESTORE = None


def _run_summary(raw: bytes, msgtype: str) -> dict[str, str] | None:
    """The key/values of the plant's run-summary status in one /diagnostics message, else None
    (a malformed message raises ValueError: skipped and counted as the others)."""
    global _TYPESTORE
    if msgtype != 'diagnostic_msgs/msg/DiagnosticArray':
        return None
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_typestore

        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    try:
        array = _TYPESTORE.deserialize_cdr(raw, msgtype)
    except Exception as exc:  # noqa: BLE001 - rosbags raises several types for a bad payload
        raise ValueError(f'malformed diagnostics: {exc}') from None
    for status in array.status:
        if status.name == contract.RUN_SUMMARY_STATUS:
            return {kv.key: kv.value for kv in status.values}
    return None


def _announced_label(info: dict) -> str:
    """The label an announcement gives its node (bags before the join protocol: the controller
    type, else the role)."""
    return str(info.get('name') or (info.get('controller') or {}).get('controller_type') or info['node'])


def run_info_problem(info: dict) -> str | None:
    """What makes a recorded announcement unusable for the analysis (its rig and the fields
    the analysis reads have the wrong shape), or None."""
    rig = info.get('rig')
    if rig is not None:
        if not isinstance(rig, dict):
            return 'rig is not a mapping'
        for key in ('control_period_s', 'duration_s'):
            value = rig.get(key)
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))
                                      or not math.isfinite(value) or value <= 0):
                return f'rig.{key} is {value!r}'
    for key in ('scenario', 'controller', 'fdi', 'plant'):
        if key in info and not isinstance(info[key], dict):
            return f'{key} is not a mapping'
    scenario = info.get('scenario') or {}
    for name, spec in scenario.items():
        if isinstance(spec, dict) and 'onset_s' in spec and (
                isinstance(spec['onset_s'], bool) or not isinstance(spec['onset_s'], (int, float))):
            return f'scenario.{name}.onset_s is {spec["onset_s"]!r}'
    return None


#: Recorded run info sets the steps a bag can hold; without it no step index beyond this
#: many times the largest per-topic message count is believed (a garbage stamp must not
#: make the analysis allocate terabytes).
STEPS_PER_MESSAGE_BOUND = 4


def _step_limit(run_info: dict, data: dict) -> int:
    """One past the largest believable step index of the bag."""
    expected = _expected_steps_of(run_info)
    if expected is not None:
        return expected + 1   # + the sample at the run's end
    return STEPS_PER_MESSAGE_BOUND * max((len(entry.keys) for entry in data.values()), default=0) + 1


#: metadata.yaml custom data the recorder writes when a loop topic had several publishers.
FOREIGN_PUBLISHERS_KEY = 'ehra.foreign_publishers'
#: metadata.yaml custom data: loop topic -> the topic holding a copy of each of its samples that
#: a foreign publisher sent (the recorder attributes them by publisher GID); the loop topic
#: itself holds every sample, as on the wire.
FOREIGN_COPIES_KEY = 'ehra.foreign_copies'


#: metadata.yaml custom data: loop topic -> the topic holding a copy of each of its samples
#: that the recorder could not attribute (taken after a second publisher came and before the
#: per-GID copy worked: ehra_ros.ros.attribution); the analysis leaves them out too.
UNATTRIBUTED_COPIES_KEY = 'ehra.unattributed_copies'


def foreign_copy_topic(topic: str) -> str:
    """Where the recorder copies a loop topic's foreign samples: beside it, e.g.
    /ehra/valve_command/foreign."""
    return f'{topic}/foreign'


def unattributed_copy_topic(topic: str) -> str:
    """Where the recorder copies a loop topic's samples it cannot attribute, e.g.
    /ehra/valve_command/unattributed."""
    return f'{topic}/unattributed'


def _custom_mapping(custom: dict, key: str) -> dict:
    """The JSON object the recorder wrote under ``key`` of metadata.yaml's custom data ({} when
    absent or not a JSON object: a damaged mark is no mark)."""
    import json

    try:
        value = json.loads(custom.get(key) or '{}')
    except (ValueError, TypeError):
        return {}
    return value if isinstance(value, dict) else {}


def _foreign_publishers(custom: dict) -> dict:
    """topic -> publisher names of the loop topics that had several (the recorder's mark)."""
    return {str(t): [str(n) for n in names] for t, names in _custom_mapping(custom, FOREIGN_PUBLISHERS_KEY).items()
            if isinstance(names, list)}


def _copies(custom: dict, key: str) -> dict[str, str]:
    """loop topic -> the topic with the copies of some of its samples (the recorder's mark
    ``key``: FOREIGN_COPIES_KEY or UNATTRIBUTED_COPIES_KEY)."""
    return {str(t): str(c) for t, c in _custom_mapping(custom, key).items()}


def _copied_samples(reader, copy_topics: dict[str, str]) -> dict[str, dict[bytes, int]]:
    """loop topic -> {raw sample: how many times} of the samples the recorder copied to
    ``copy_topics`` (copy topic -> loop topic)."""
    connections = [c for c in reader.connections if c.topic in copy_topics]
    found: dict[str, dict[bytes, int]] = {}
    if connections:
        for connection, _, raw in reader.messages(connections=connections):
            samples = found.setdefault(copy_topics[connection.topic], {})
            samples[bytes(raw)] = samples.get(bytes(raw), 0) + 1
    return found


def _left_out(topic: str, raw: bytes, left_out) -> bool:
    """True (and counted, under the first kind of copy that has it) if ``raw`` is a sample of
    ``topic`` the recorder copied aside: a copy leaves out one recorded sample with the same
    bytes.  A foreign sample taken before the GID copy worked has both copies, of one sample."""
    found = False
    for copied, counter in left_out:
        samples = copied.get(topic)
        if samples and samples.get(raw, 0) > 0:
            samples[raw] -= 1
            if not found:
                counter[topic] = counter.get(topic, 0) + 1
            found = True
    return found


def _contract_version(custom: dict) -> int:
    """The contract a bag was recorded with (the recorder's custom data; 1 before it said)."""
    try:
        return int(custom.get(CONTRACT_VERSION_KEY, 1))
    except (ValueError, TypeError):
        return 1


def _step_signals(data: dict[str, _TopicData], period_s: float | None, limit: int,
                  foreign_topics=frozenset()) -> tuple[dict, dict, dict, dict]:
    """Every step signal the bag has, as arrays indexed by the control step, for the scalar
    ones the steps that had a message, per topic the messages skipped (a step outside [0,
    ``limit``), a stamp off the control grid, a second message for a step: the first one is
    kept), and per topic of ``foreign_topics`` (several publishers: the recorder's mark) the
    steps left out because they had several messages: the bag does not say which one is the
    graph's own, so no value of such a step is used (NaN)."""
    if period_s is None:
        period_s = 1.0
    period_ns = period_s * 1e9
    columns: dict[str, dict[int, tuple]] = {}
    skipped: dict[str, int] = {}
    ambiguous: dict[str, int] = {}
    for topic, entry in data.items():
        by_step = {}
        repeated = set()
        for index, (key, values) in enumerate(zip(entry.keys, entry.values)):
            step = index if key is None else round(key / period_ns)
            if (not 0 <= step < limit or (step in by_step and topic not in foreign_topics)
                    or (key is not None and abs(key - step * period_ns) > GRID_TOLERANCE * period_ns)):
                skipped[topic] = skipped.get(topic, 0) + 1
                continue
            if step in by_step:
                repeated.add(step)
            by_step[step] = values
        for step in repeated:
            del by_step[step]
        if repeated:
            ambiguous[topic] = len(repeated)
        columns[topic] = by_step
    steps = 1 + max((max(c) for c in columns.values() if c), default=-1)

    def gather(topic: str, width: int, pick=None) -> np.ndarray | None:
        by_step = columns.get(topic)
        if by_step is None:
            return None
        out = np.full((steps, width), math.nan)
        for k, values in by_step.items():
            out[k] = values if pick is None else pick(values)
        return out

    series: dict[str, np.ndarray] = {}
    present: dict[str, np.ndarray] = {}

    def mark(name: str, topic: str) -> None:
        mask = np.zeros(steps, dtype=bool)
        mask[list(columns[topic])] = True
        present[name] = mask

    def joined(topics_: tuple[str, ...], reference: str | None) -> np.ndarray | None:
        """t, angle, velocity, P1, P2 (and q_d) from the reading messages of one stamp; t is NaN
        for a step that misses one of them (the readings themselves may be NaN: read-out
        failures)."""
        names = topics_ + ((reference,) if reference else ())
        if any(t not in columns for t in names):
            return None
        joint, p1, p2 = gather(topics_[0], 3), gather(topics_[1], 1), gather(topics_[2], 1)
        block = [np.arange(steps)[:, None] * period_s, joint[:, :2], p1, p2]
        if reference:
            block.append(gather(reference, 3)[:, :1])
        result = np.hstack(block)
        for name in names:
            present = np.zeros(steps, dtype=bool)
            present[list(columns[name])] = True
            result[~present, 0] = math.nan
        return result

    truth = gather(contract_v1.TRUTH_STATE, 6)
    series_truth = truth if truth is not None else joined(contract.RAW_SENSOR_TOPICS, contract.REFERENCE)
    if series_truth is not None:
        series[TRUTH] = series_truth
    measured = gather(contract_v1.MEASURED_SENSORS, 5)
    if measured is None:
        measured = joined(contract.MEASURED_SENSOR_TOPICS, None)
    if measured is not None:
        series[MEASURED] = measured
    for name, topic in ((COMMAND, contract.VALVE_COMMAND), (ESTIMATED_ANGLE, contract.ESTIMATED_ANGLE)):
        entry = data.get(topic)
        if entry is None:
            continue
        if entry.msgtype == 'sensor_msgs/msg/JointState':
            field_index = 2 if topic == contract.VALVE_COMMAND else 0
            series[name] = gather(topic, 1, lambda v, i=field_index: (v[i],))[:, 0]
        else:
            series[name] = gather(topic, 1)[:, 0]
        mark(name, topic)
    for name, topic in ((FAULT_FLAG, contract.FAULT_FLAG), (FAULT_ESTIMATE, contract.FAULT_ESTIMATE)):
        if topic in columns:
            series[name] = gather(topic, 1)[:, 0]
            mark(name, topic)
    for name, topic in ((TRUTH_FAULTS, contract.TRUTH_FAULTS), (CONTROLLER_STATE, contract.CONTROLLER_STATE),
                        (ACTUATOR_FAULTS, contract.ACTUATOR_FAULTS), (SENSOR_ISOLATION, contract.SENSOR_ISOLATION)):
        if topic in columns:
            series[name] = gather(topic, len(contract.LAYOUTS[topic]))
    return series, present, skipped, ambiguous


def complete_steps(run: RecordedRun, signals: tuple[str, ...]) -> int:
    """Steps 0 .. n-1 for which every one of ``signals`` has a value (a missing one ends it)."""
    present = np.ones(min(len(run.series[s]) for s in signals), dtype=bool)
    for name in signals:
        values = run.series[name][:len(present)]
        present &= ~np.isnan(values if values.ndim == 1 else values[:, 0])
    missing = np.flatnonzero(~present)
    return int(missing[0]) if len(missing) else len(present)


def run_metrics(run: RecordedRun) -> RunMetrics:
    """The paper's metrics of a recorded run (same function as the in-process runner).

    The steps analysed run from the first to the last with the true state and the true
    faults (the plant's and the injector's record of what happened); a bag that misses its
    first steps (the recording began late) is analysed from its first such step, noted with
    the time it starts at.  One of them missing at a step in between (a message lost or
    malformed) takes the previous step's values, noted, so one bad message does not cut the
    run short.  A step whose command, flag or f_s_hat is missing from the bag (a message the
    recorder lost, or a sample a realtime consumer gave up) takes the previous step's value,
    as the plant holds a command, and a note says how many were filled.  A signal the bag
    lacks altogether (or before its first message) is noted and the metrics that need it
    are left out (NaN, or none for the detection); without the true state there is nothing
    to analyse (BagError, one line)."""
    with warnings.catch_warnings():
        # A bag no rule here foresaw must give one line, never numpy's warning text.
        warnings.simplefilter('error', RuntimeWarning)
        return _run_metrics(run)


def _run_metrics(run: RecordedRun) -> RunMetrics:
    period = run.control_period_s
    if TRUTH not in run.series:
        topics = ', '.join(contract.RAW_SENSOR_TOPICS)
        raise BagError(f'bag {run.path} cannot be analysed: it holds no true state ({topics} and '
                       f'{contract.REFERENCE}, the plant\'s): the recording lost every one of them')
    truth = run.series[TRUTH]
    if TRUTH_FAULTS in run.series:
        faults = run.series[TRUTH_FAULTS]
    else:
        run.notes.append(f'the bag holds no {contract.TRUTH_FAULTS}: the true sensor fault is unknown, so the f_s_hat '
                         'RMSE is left out')
        faults = np.full((len(truth), len(contract.LAYOUTS[contract.TRUTH_FAULTS])), math.nan)
        faults[:, 0] = np.arange(len(truth)) * period
    steps = min(len(truth), len(faults))
    truth, faults = truth[:steps], faults[:steps]
    faults_known = TRUTH_FAULTS in run.series
    both = ~np.isnan(truth[:, 0]) & (~np.isnan(faults[:, 0]) if faults_known else True)
    if not both.any():
        raise BagError(f'bag {run.path} cannot be analysed: no step has both the true state and the true faults '
                       f'({contract.TRUTH_FAULTS})')
    first = int(np.flatnonzero(both)[0])
    last = int(np.flatnonzero(both)[-1]) + 1
    if first > 0:
        run.notes.append(f'the bag misses its first {first} step(s) (t < {first * period:.6g} s: the recording '
                         f'began late or lost them): metrics from t = {first * period:.6g} s')
    truth, faults, window = truth[first:last], faults[first:last], both[first:last]
    if not window.all():
        truth, truth_gaps = _hold_rows(truth, window, period, first)
        faults, _ = _hold_rows(faults, window, period, first)
        run.notes.append(f'true state / true faults: {truth_gaps} step(s) without one of them (a message lost '
                         'or malformed) took the previous step\'s values')
    n = len(truth)
    expected = _expected_steps(run)
    if expected is not None and first + n < expected:
        run.notes.append(f'incomplete bag: only steps {first} to {first + n - 1} of {expected} are there '
                         f'(messages were lost while recording, or the run was cut short); metrics of those {n}')
    filled = {}
    for name, topic in ((COMMAND, contract.VALVE_COMMAND), (FAULT_FLAG, contract.FAULT_FLAG),
                        (FAULT_ESTIMATE, contract.FAULT_ESTIMATE)):
        if name not in run.series:
            run.notes.append(f'the bag holds no {topic} at all: the metrics of {name} are left out')
            filled[name] = np.full(n, math.nan)
            continue
        series = np.full(first + n, math.nan)
        present = np.zeros(first + n, dtype=bool)
        recorded = run.series[name][:first + n]
        series[:len(recorded)] = recorded
        present[:len(recorded)] = run.present[name][:first + n]
        values, gaps = _hold_last(series, present)
        values = values[first:]
        filled[name] = values
        if gaps:
            run.notes.append(f'{name}: {gaps} step(s) without a message took the previous value')
        before = int(np.argmax(present[first:])) if present[first:].any() else n
        if before:
            run.notes.append(f'{name}: no message for the first {before} step(s) analysed (t = {first * period:.6g} '
                             f'to {(first + before - 1) * period:.6g} s): left out there')
    contacts = end_stop_contacts(run, truth[:, 1], first)
    if contacts is not None and contacts[0]:
        count, on_steps, first_s, stop_rad = contacts
        run.notes.append(f'the vane ran onto its end stop (+-{math.degrees(stop_rad):.4g} deg) {count} time(s), '
                         f'first at t = {first_s:.6g} s; {on_steps} step(s) on a stop')
    if faults_known and np.abs(truth[:, 0] - faults[:, 0]).max(initial=0.0) > 1e-9:
        raise BagError(f'bag {run.path}: truth topics are not aligned by sample time')
    onset = run.scenario.get('sensor_fault', {}).get('onset_s') if run.scenario.get('sensor_fault') else None
    command = filled[COMMAND]
    flag = filled[FAULT_FLAG]
    metrics = compute_metrics(
        time_s=truth[:, 0], true_angle_rad=truth[:, 1], reference_rad=truth[:, 5],
        command_V=np.nan_to_num(command, nan=0.0), fault_flag=np.nan_to_num(flag, nan=0.0) > 0.5,
        fault_estimate_rad=filled[FAULT_ESTIMATE], true_sensor_fault_rad=faults[:, 1],
        sample_period_s=period, sensor_fault_onset_s=onset,
        scenario_name=str(run.scenario.get('name', '?')), controller=run.controller_type)
    # What the bag lacks is left out, not read as 0 V or "no alarm".
    finite_command = np.abs(command[np.isfinite(command)])
    changes = {'max_abs_command_V': float(finite_command.max()) if finite_command.size else math.nan}
    if FAULT_FLAG not in run.series:
        changes.update(detection_time_s=None, max_abs_error_after_recovery_deg=None)
    if (not faults_known or FAULT_ESTIMATE not in run.series or metrics.fault_estimate_rmse_deg is not None
            and not math.isfinite(metrics.fault_estimate_rmse_deg)):
        changes['fault_estimate_rmse_deg'] = None
    return dataclasses.replace(metrics, **changes)


def end_stop_contacts(run: RecordedRun, true_angle_rad: np.ndarray, first_step: int = 0):
    """(contacts, steps on a stop, time of the first contact [s], stop angle [rad]) from the
    true angle and the plant's announced end_stop_angle_rad; None when the plant announced
    none (bags before the end stops)."""
    stop = (run.run_info.get('plant', {}).get('plant') or {}).get('end_stop_angle_rad')
    if isinstance(stop, bool) or not isinstance(stop, (int, float)) or not stop > 0:
        return None
    on_stop = np.abs(np.nan_to_num(true_angle_rad)) >= stop
    starts = np.flatnonzero(on_stop & ~np.concatenate(([False], on_stop[:-1])))
    first_s = float((first_step + starts[0]) * run.control_period_s) if len(starts) else math.nan
    return len(starts), int(on_stop.sum()), first_s, float(stop)


def _hold_last(values: np.ndarray, present: np.ndarray) -> tuple[np.ndarray, int]:
    """``values`` with each step that had no message (``present`` false) after the first one
    that had replaced by the previous step's value, and the number replaced."""
    values = np.array(values, dtype=float)
    gaps = ~present[:len(values)]
    if not gaps.any():
        return values, 0
    index = np.where(gaps, 0, np.arange(len(values)))
    np.maximum.accumulate(index, out=index)
    held = values[index]
    filled = gaps & present[index]
    held[gaps & ~filled] = np.nan
    return held, int(filled.sum())


def _hold_rows(rows: np.ndarray, present: np.ndarray, period_s: float, first_step: int = 0) -> tuple[np.ndarray, int]:
    """``rows`` (time first; row i is step ``first_step`` + i) with each row not ``present``
    replaced by the previous present one, its time kept at step k * period; and the number
    replaced (the first row must be present)."""
    index = np.where(present, np.arange(len(rows)), 0)
    np.maximum.accumulate(index, out=index)
    held = rows[index].copy()
    gaps = ~present
    held[gaps, 0] = (first_step + np.flatnonzero(gaps)) * period_s
    return held, int(gaps.sum())


def _first_column(values: np.ndarray) -> np.ndarray:
    return values if values.ndim == 1 else values[:, 0]


def _expected_steps(run: RecordedRun) -> int | None:
    """Steps the run was configured for (rig duration / control period), if the run info says."""
    return _expected_steps_of(run.run_info)


def _expected_steps_of(run_info: dict) -> int | None:
    for info in run_info.values():
        rig = info.get('rig') or {}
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
    """The step signals of ``run`` cut to the steps the truth has (truth is required)."""
    if TRUTH not in run.series:
        raise BagError(f'bag {run.path} lacks the true state (raw readings and reference)')
    n = complete_steps(run, (TRUTH,))
    truth = run.series[TRUTH][:n]

    def column(name, index=None):
        if name not in run.series:
            return None
        values = run.series[name][:n]
        return values if index is None else values[:, index]

    return StepSeries(
        time_s=truth[:, 0], true_angle_rad=truth[:, 1], reference_rad=truth[:, 5],
        chamber_1_pressure_Pa=truth[:, 3], chamber_2_pressure_Pa=truth[:, 4],
        measured_angle_rad=column(MEASURED, 1), command_V=column(COMMAND),
        fault_flag=None if FAULT_FLAG not in run.series else column(FAULT_FLAG) > 0.5,
        estimated_angle_rad=column(ESTIMATED_ANGLE), fault_estimate_rad=column(FAULT_ESTIMATE),
        true_sensor_fault_rad=column(TRUTH_FAULTS, 1),
        leakage_coefficient_m4_sqrtN_s=column(TRUTH_FAULTS, 2),
        true_disturbance_rad_s2=column(TRUTH_FAULTS, 3),
        disturbance_estimate_rad_s2=column(CONTROLLER_STATE, 3),
        leakage_estimate_rad_s3=column(CONTROLLER_STATE, 4))


def fault_onsets_s(run: RecordedRun) -> dict[str, float]:
    """Onset time [s] of each fault the run's scenario injects ('sensor_fault', 'leakage', ...)."""
    return {name: float(spec['onset_s']) for name, spec in run.scenario.items()
            if isinstance(spec, dict) and 'onset_s' in spec}


def detection_threshold_deg(run: RecordedRun) -> float | None:
    """chi of eq 23 [deg] as the recorded fdi node announced it."""
    value = run.run_info.get('fdi', {}).get('fdi', {}).get('threshold_deg')
    return None if value is None else float(value)


def compare_table(runs: list[tuple[RecordedRun, RunMetrics]]) -> str:
    """One table over runs of different controllers and FDIs, built-in and external (the
    announced names), with the paper's L2 beside ours where the paper has the method, and a
    line with the paper's figures of each case in the table."""
    from ..model.metrics import PAPER_L2_DEG

    def who(run: RecordedRun, role: str, name: str) -> str:
        return f'{name} ({"external" if run.is_external(role) else "ours"})'

    def number(value, spec: str = '.4g') -> str:
        return '-' if value is None else format(value, spec)

    header = ('case', 'run', 'controller', 'fdi', 'L2 [deg]', 'paper', 'L2/paper', 'IAE [deg s]', 'detect [s]',
              'false al.', 'max|u| [V]', 'samples', 'bag')
    rows = []
    for run, m in runs:
        paper = m.paper_l2_error_deg
        rows.append((number(m.case, 'd'), run.controller_type, who(run, 'controller', run.controller_name),
                     who(run, 'fdi', run.fdi_name), number(m.l2_error_deg), number(paper, '.2f'),
                     number(None if not paper else m.l2_error_deg / paper, '.2f'), number(m.iae_deg_s, '.3f'),
                     number(m.detection_time_s, '.3f') if m.detection_time_s is not None else 'never',
                     str(m.false_alarms_before_onset), number(m.max_abs_command_V, '.2f'), str(m.samples),
                     run.path.name))
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    left = {1, 2, 3, 12}

    def line(cells) -> str:
        return '  '.join(c.ljust(w) if i in left else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))

    lines = [line(header), '-' * len(line(header)), *(line(r) for r in rows)]
    for case in sorted({m.case for _, m in runs if m.case in PAPER_L2_DEG}):
        lines.append(f'paper, case {case} (L2 [deg]): ' + ', '.join(
            f'{name.upper()} {value:g}' for name, value in PAPER_L2_DEG[case].items()))
    return '\n'.join(lines)


def sensor_isolation_report(run: RecordedRun) -> dict | None:
    """model.isolation.isolation_report of a bag with /ehra/fdi/isolation (None for older bags):
    per sensor fault of the run's scenario the detection latency and the isolated sensor, and the
    false alarms."""
    from ..model.isolation import isolation_report

    if SENSOR_ISOLATION not in run.series or TRUTH not in run.series:
        return None
    n = complete_steps(run, (TRUTH,))
    values = run.series[SENSOR_ISOLATION][:n]
    codes = np.where(np.isnan(values[:, 1]), 0, values[:, 1])
    return isolation_report(run.series[TRUTH][:n, 0], codes, run.scenario)
