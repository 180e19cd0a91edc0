"""The contract table, the CDR codec (against rosbags' serializer, both byte orders) and the
pairing of one step's messages by stamp.  Pure: no ROS graph."""
import math
import re
from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from ehra_ros.ros import cdr, contract, messages
from ehra_ros.model.plant import SensorSample

STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types
ROOT = Path(__file__).resolve().parents[1]


def header(stamp_ns: int, frame_id: str = contract.FRAME_ID):
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec), frame_id=frame_id)


def rosbags_cdr(message, little_endian=True) -> bytes:
    return bytes(STORE.serialize_cdr(message, message.__msgtype__, little_endian=little_endian))


def array(values):
    return np.asarray(values, dtype=np.float64)


# --- the table ------------------------------------------------------------------------------
def test_every_topic_is_produced_and_consumed_by_nodes_of_the_graph():
    nodes = set(contract.GRAPH_NODES)
    for entry in contract.TOPICS:
        assert entry.producer in nodes | {'*'}, entry.name
        assert set(entry.consumers) <= nodes, entry.name
        assert entry.qos in ('step', 'latched', 'events') and entry.rate in ('step', 'clock', 'latched', 'event')
        assert entry.name == contract.CLOCK or contract.is_recorded(entry.name)
        if entry.stamped_after:
            leader = contract.topic(entry.stamped_after)
            assert leader.producer == entry.producer and leader.stamp == contract.STAMP_HEADER
        if entry.stamp == contract.STAMP_HEADER:
            assert entry.msgtype.startswith(('sensor_msgs/', 'diagnostic_msgs/')), entry.name
    # every loop input has exactly one producer and the loop closes: plant -> ... -> plant
    assert [t.name for t in contract.subscribed_by('plant') if t.rate == 'step'] == [
        contract.ACTUATOR_FAULTS, contract.VALVE_COMMAND]
    assert {t.name for t in contract.subscribed_by('controller')} >= {
        *contract.MEASURED_SENSOR_TOPICS, contract.ESTIMATED_ANGLE, contract.FAULT_FLAG}


def test_subscriber_counts_come_from_the_consumers():
    # 4 graph nodes + the recorder's time source and its recording subscription
    assert contract.subscriber_count(contract.CLOCK, recording=True) == 6
    assert contract.subscriber_count(contract.CLOCK, recording=True, use_sim_time=False) == 1
    assert contract.subscriber_count(contract.CLOCK, recording=False, use_sim_time=False) == 0
    assert contract.subscriber_count(contract.MEASURED_JOINT_STATE, recording=True) == 3   # fdi, controller, recorder
    assert contract.subscriber_count(contract.TRUTH_FAULTS, recording=False) == 0


def test_readme_topic_table_is_the_contract_table():
    readme = (ROOT / 'README.md').read_text()
    assert contract.markdown_table() in readme, 'README topic table differs: run `ehra contract --update-readme`'
    join_protocol = (ROOT / 'docs' / 'join_protocol.md').read_text()
    assert contract.schema_markdown() in join_protocol, ('docs/join_protocol.md announcement schema differs: run '
                                                         '`ehra contract --update-readme`')


# --- CDR --------------------------------------------------------------------------------------
STAMP = 4_626_000_001


@pytest.mark.parametrize('little_endian', [True, False])
def test_joint_state_decodes_what_rosbags_encodes(little_endian):
    message = T['sensor_msgs/msg/JointState'](header=header(STAMP), name=['vane', 'other'], position=array([0.1, 2.0]),
                                              velocity=array([-0.2, 3.0]), effort=array([]))
    decoded = cdr.decode_joint_state(rosbags_cdr(message, little_endian))
    assert decoded.stamp_ns == STAMP and decoded.frame_id == contract.FRAME_ID
    assert decoded.name == ('vane', 'other') and decoded.position == (0.1, 2.0) and decoded.effort == ()
    assert decoded.value('vane', 'velocity') == -0.2 and math.isnan(decoded.value('vane', 'effort'))
    assert math.isnan(decoded.value('missing', 'position'))


@pytest.mark.parametrize('names, position, velocity, effort', [
    (['vane'], [0.1], [0.2], [0.3]), (['servo_valve'], [], [], [-9.5]), (['vane'], [1.0], [], []),
    (['a', 'bb', 'ccc'], [1.0, 2.0, 3.0], [], [4.0, 5.0, 6.0])])
def test_joint_state_encoder_equals_rosbags(names, position, velocity, effort):
    ours = cdr.encode_joint_state(STAMP, contract.FRAME_ID, names, position, velocity, effort)
    theirs = T['sensor_msgs/msg/JointState'](header=header(STAMP), name=names, position=array(position),
                                             velocity=array(velocity), effort=array(effort))
    assert ours == rosbags_cdr(theirs)
    back = STORE.deserialize_cdr(ours, 'sensor_msgs/msg/JointState')
    assert list(back.name) == names and list(back.effort) == effort


def test_other_encoders_equal_rosbags():
    pressure = T['sensor_msgs/msg/FluidPressure'](header=header(STAMP), fluid_pressure=5.05e6, variance=2.5e9)
    assert cdr.encode_fluid_pressure(STAMP, contract.FRAME_ID, 5.05e6, 2.5e9) == rosbags_cdr(pressure)
    assert cdr.decode_fluid_pressure(rosbags_cdr(pressure, False)) == (STAMP, contract.FRAME_ID, 5.05e6, 2.5e9)
    dim = T['std_msgs/msg/MultiArrayDimension'](label='a,b,c', size=3, stride=3)
    layout = T['std_msgs/msg/MultiArrayLayout'](dim=[dim], data_offset=0)
    multi = T['std_msgs/msg/Float64MultiArray'](layout=layout, data=array([1.5, -2.5, 3.5]))
    assert cdr.encode_float64_array('a,b,c', [1.5, -2.5, 3.5]) == rosbags_cdr(multi)
    assert cdr.Float64ArrayEncoder('a,b,c', 3)([1.5, -2.5, 3.5]) == rosbags_cdr(multi)
    assert cdr.decode_float64_array(rosbags_cdr(multi, False)) == ('a,b,c', (1.5, -2.5, 3.5))
    assert cdr.encode_float64(-0.25) == rosbags_cdr(T['std_msgs/msg/Float64'](data=-0.25))
    assert cdr.decode_bool(rosbags_cdr(T['std_msgs/msg/Bool'](data=True)))
    clock = T['rosgraph_msgs/msg/Clock'](clock=header(STAMP).stamp)
    assert cdr.encode_clock(STAMP) == rosbags_cdr(clock) and cdr.read_stamp_ns(rosbags_cdr(clock, False)) == STAMP


@pytest.mark.parametrize('raw', [b'', b'\x00\x01\x00', b'\x07\x07\x00\x00' + bytes(40),
                                 cdr.encode_joint_state(1, 'f', ['vane'], [1.0])[:-3],
                                 b'\x00\x01\x00\x00' + bytes(8) + b'\xff\xff\xff\x7f' + bytes(8)])
def test_malformed_bytes_raise_cdr_error(raw):
    with pytest.raises(cdr.CdrError):
        cdr.decode_joint_state(raw)


def test_huge_sequence_count_is_refused_without_allocating():
    raw = bytearray(cdr.encode_joint_state(1, 'f', ['vane'], [1.0]))
    raw[-4:] = (2 ** 31).to_bytes(4, 'little')      # the (empty) effort's count
    with pytest.raises(cdr.CdrError, match='longer than the message'):
        cdr.decode_joint_state(bytes(raw))


# --- messages of one sample -----------------------------------------------------------------
def test_sample_time_from_the_stamp_is_the_plant_float():
    period = 1e-3
    for k in (0, 1, 3, 4626, 19999, 123457):
        t = k * period
        assert messages.sample_time_s(messages.stamp_ns(t), period) == t      # bit for bit
    assert messages.sample_time_s(1_234_567, period) == 1.234567e-3            # off the grid: the stamp itself


def test_readings_round_trip_and_carry_the_torque():
    sample = SensorSample(2.5, 0.1, -0.2, 6.0e6, 4.0e6)
    raws = messages.encode_readings(sample, 1.2e-4, (1.0, 2.0))
    parts = {}
    for part, raw in zip(messages.READING_PARTS, raws):
        stamp, parts[part], _ = messages.decode_reading_part(part, raw)
        assert stamp == 2_500_000_000
    assert messages.sample_of(2.5, parts) == sample
    assert cdr.decode_joint_state(raws[0]).effort == (pytest.approx(1.2e-4 * 2.0e6),)
    assert cdr.decode_fluid_pressure(raws[2]).variance_Pa2 == 2.0


def test_step_assembler_pairs_by_stamp_and_counts_what_it_drops():
    assembler = messages.StepAssembler(('a', 'b'))
    assert assembler.add('a', 10, 1) is None
    assert assembler.add('a', 10, 9) is None and assembler.duplicates == 1      # second 'a' of stamp 10
    assert assembler.add('b', 20, 2) is None                                   # another step waits
    assert assembler.add('b', 10, 3) == (10, {'a': 1, 'b': 3})
    assert assembler.add('a', 30, 4) is None
    assert assembler.add('b', 30, 5) == (30, {'a': 4, 'b': 5})
    assert assembler.given_up == 1 and 20 not in assembler.pending            # step 20 lost its 'a'
    assert assembler.add('a', 20, 6) is None and assembler.late == 1           # late: step 30 is done
    assert assembler.dropped == 3


def test_step_assembler_table_is_bounded():
    assembler = messages.StepAssembler(('a', 'b'), max_pending=4)
    for stamp in range(100):
        assembler.add('a', stamp, stamp)
    assert len(assembler.pending) == 4 and assembler.given_up == 96


def test_ordered_pairing_matches_the_kth_value_with_the_kth_stamp_in_any_arrival_order():
    pairing = messages.OrderedPairing()
    assert pairing.add_value(True) == []
    assert pairing.add_value(False) == []
    assert pairing.add_stamp(10, 0.5) == [(10, 0.5, True)]
    assert pairing.add_stamp(20, 0.6) == [(20, 0.6, False)]
    assert pairing.add_stamp(30, 0.7) == [] and pairing.add_value(True) == [(30, 0.7, True)]


def test_latency_stats():
    stats = messages.LatencyStats.of([0.003, 0.001, 0.002] + [0.001] * 97)
    assert stats.count == 100 and stats.median_s == 0.001 and stats.max_s == 0.003 and stats.p99_s == 0.002


def test_layout_codec_refuses_another_layout():
    codec = messages.LayoutCodec(contract.ACTUATOR_FAULTS)
    assert codec.decode(codec.encode([1.0, 2.0, 3.0, 4.0])) == (1.0, 2.0, 3.0, 4.0)
    with pytest.raises(cdr.CdrError, match='expected'):
        codec.decode(cdr.encode_float64_array('x,y,z,w', [1.0, 2.0, 3.0, 4.0]))
    with pytest.raises(cdr.CdrError):
        codec.decode(cdr.encode_float64_array(codec.label, [1.0, 2.0]))


def test_no_module_writes_a_topic_name_by_hand():
    """Topic names live in ehra_ros.ros.contract (and the old ones in contract_v1) only."""
    pattern = re.compile(r"""['"]/ehra/[a-z_/]+['"]""")
    allowed = {'contract.py', 'contract_v1.py'}
    offenders = [f'{p.relative_to(ROOT)}:{n + 1}' for p in (ROOT / 'ehra_ros').rglob('*.py') if p.name not in allowed
                 for n, line in enumerate(p.read_text().splitlines()) if pattern.search(line)]
    assert offenders == []


# --- the join protocol ------------------------------------------------------------------------
def test_a_valid_announcement_has_no_errors_and_extra_fields_are_free():
    info = {'node': 'controller', 'name': 'my_pid', 'contract_version': contract.CONTRACT_VERSION,
            'rig': {'control_period_s': 0.001}, 'parameters': {'kp': 50.0}}
    assert contract.validate_announcement(info, 0.001) == []
    assert contract.read_announcement(json_text(info)) == (info, [])


@pytest.mark.parametrize('info, problem', [
    ({'node': 'controller', 'contract_version': 2}, "missing field 'name'"),
    ({'name': 'x', 'contract_version': 2}, "missing field 'node'"),
    ({'node': 'controller', 'name': 'x'}, "missing field 'contract_version'"),
    ({'node': 'ctrl', 'name': 'x', 'contract_version': 2}, "'node' is 'ctrl'"),
    ({'node': 'fdi', 'name': 'my fdi', 'contract_version': 2}, "'name' is 'my fdi'"),
    ({'node': 'fdi', 'name': '', 'contract_version': 2}, "'name' is ''"),
    ({'node': 'fdi', 'name': 'x', 'contract_version': 1}, "'contract_version' is 1"),
    ({'node': 'fdi', 'name': 'x', 'contract_version': '2'}, "'contract_version' is '2'"),
    ({'node': 'fdi', 'name': 'x', 'contract_version': 2, 'rig': {'control_period_s': 0.002}},
     "'rig.control_period_s' is 0.002 s, the rig runs at 0.001 s"),
    ({'node': 'fdi', 'name': 'x', 'contract_version': 2, 'rig': []}, "'rig' is not a JSON object"),
    ([1, 2], 'not a JSON object but list'),
])
def test_an_invalid_announcement_names_each_problem(info, problem):
    errors = contract.validate_announcement(info, 0.001)
    assert any(problem in error for error in errors), errors


def test_text_that_is_no_json_is_no_announcement():
    info, errors = contract.read_announcement('{"node": controller}')
    assert info is None and errors[0].startswith('not JSON')


def test_the_schema_document_states_the_rules_the_validator_checks():
    schema = contract.ANNOUNCEMENT_SCHEMA
    assert schema['required'] == ['node', 'name', 'contract_version']
    assert schema['properties']['contract_version'] == {'const': contract.CONTRACT_VERSION,
                                                        'description': schema['properties']['contract_version']['description']}
    assert set(contract.EXTERNAL_ROLES) <= set(schema['properties']['node']['enum'])
    assert contract.topic(contract.REFERENCE).consumers == ('controller',)  # a user's controller pairs it by stamp


def json_text(value) -> str:
    import json

    return json.dumps(value)
