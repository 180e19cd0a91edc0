"""ehra_ros.offline.bag_writer.BagWriter: the bag it writes is what rosbag2 Jazzy writes, read back by
rosbags, mcap (CRCs validated), mcap_ros2 (Foxglove's decoder path) and a streaming reader
after a simulated SIGKILL.  Pure Python, no ROS graph."""
from __future__ import annotations

import shutil
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore

from ehra_ros.offline.bag_writer import (BagWriter, LIBRARY, METADATA_RECORD_NAME, ROS_DISTRO,
                                         _resolve_chunk_flush, qos_profiles_yaml)

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
JOINT_STATE = 'sensor_msgs/msg/JointState'
FLOAT64 = 'std_msgs/msg/Float64'
STRING = 'std_msgs/msg/String'
INFINITE = QosTime(9223372036, 854775807)
#: Key order of a QoS profile in rosbag2's YAML (rosbag2_storage/src/rosbag2_storage/qos.cpp).
ROSBAG2_QOS_KEYS = ['history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan',
                    'liveliness', 'liveliness_lease_duration', 'avoid_ros_namespace_conventions']


def qos(latched: bool = False, best_effort: bool = False, depth: int = 10) -> Qos:
    return Qos(history=QosHistory.KEEP_LAST, depth=depth,
               reliability=QosReliability.BEST_EFFORT if best_effort else QosReliability.RELIABLE,
               durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               deadline=INFINITE, lifespan=INFINITE, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=INFINITE, avoid_ros_namespace_conventions=False)


TOPICS = {  # topic -> (type, offered QoS profiles)
    '/joint_states': (JOINT_STATE, [qos(best_effort=True, depth=5)]),
    '/ehra/a': (FLOAT64, [qos(), qos(best_effort=True, depth=1)]),  # two publishers
    '/ehra/b': (FLOAT64, [qos()]),                                  # same type: one schema
    '/ehra/run_info': (STRING, [qos(latched=True, depth=1)]),
}


def definition(msgtype: str):
    return TYPESTORE.generate_msgdef(msgtype, ros_version=2)[0], TYPESTORE.hash_rihs01(msgtype)


def joint_state(stamp_ns: int, value: float):
    types = TYPESTORE.types
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    header = types['std_msgs/msg/Header'](stamp=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec),
                                          frame_id='base')
    return types[JOINT_STATE](header=header, name=['j1', 'j2'],
                              position=np.array([value, -value]), velocity=np.array([1.0, 2.0]),
                              effort=np.array([], dtype=np.float64))


def make_message(msgtype: str, stamp_ns: int, value: float):
    if msgtype == JOINT_STATE:
        return joint_state(stamp_ns, value)
    if msgtype == FLOAT64:
        return TYPESTORE.types[FLOAT64](data=value)
    return TYPESTORE.types[STRING](data=f'run {value}')


def schedule():
    """(topic, log time ns, value) in write order: each topic in order, the topics interleaved
    out of order (a late /ehra/a batch goes back 40 ms; run_info comes last with the earliest
    stamp)."""
    items = []
    for step in range(30):
        items.append(('/joint_states', 1_000_000_000 + step * 10_000_000, float(step)))
        if step % 3 == 2:  # /ehra/a arrives in batches of 3, stamped 20..40 ms earlier
            items += [('/ehra/a', 1_000_000_000 + (step - 2 + k) * 10_000_000 - 20_000_000, float(step + k))
                      for k in range(3)]
        items.append(('/ehra/b', 1_000_000_000 + step * 10_000_000 + 5_000_000, step / 2))
    items.append(('/ehra/run_info', 900_000_000, 7.0))
    return items


def write_bag(path: Path, *, chunk_size: int = 1024, compression: str = '', flush_every: int = 25):
    """Write the schedule; returns (writer, channel ids, [(topic, log time, raw)])."""
    writer = BagWriter(path, chunk_size=chunk_size, compression=compression)
    channels = {}
    for topic, (msgtype, profiles) in TOPICS.items():
        msgdef, rihs01 = definition(msgtype)
        channels[topic] = writer.add_connection(topic, msgtype, msgdef, rihs01, profiles)
    written = []
    for index, (topic, stamp, value) in enumerate(schedule()):
        raw = bytes(TYPESTORE.serialize_cdr(make_message(TOPICS[topic][0], stamp, value), TOPICS[topic][0]))
        writer.write(channels[topic], stamp, raw)
        written.append((topic, stamp, raw))
        if index % flush_every == flush_every - 1:
            writer.flush_chunk()
    writer.set_custom_data('ehra.run_label', 'unit test: a "quoted" label')
    return writer, channels, written


@pytest.fixture
def bag(tmp_path):
    path = tmp_path / 'bag'
    writer, channels, written = write_bag(path)
    writer.close()
    return path, channels, written


def counts_of(written):
    counts = {}
    for topic, _, _ in written:
        counts[topic] = counts.get(topic, 0) + 1
    return counts


def test_layout_and_names(bag):
    path, _, _ = bag
    assert sorted(p.name for p in path.iterdir()) == ['bag.mcap', 'metadata.yaml']


def test_rosbags_reader_reads_every_message_with_its_stamp(bag):
    path, _, written = bag
    stamps = [stamp for _, stamp, _ in written]
    with Reader(path) as reader:
        assert reader.message_count == len(written)
        assert reader.start_time == min(stamps)
        assert reader.duration == max(stamps) - min(stamps) + 1   # rosbags: end exclusive
        assert reader.end_time == max(stamps) + 1
        assert reader.ros_distro == ROS_DISTRO
        assert reader.storage.metadata.custom == {'ehra.run_label': 'unit test: a "quoted" label'}
        by_topic = {c.topic: c for c in reader.connections}
        assert set(by_topic) == set(TOPICS)
        for topic, (msgtype, profiles) in TOPICS.items():
            connection = by_topic[topic]
            assert connection.msgtype == msgtype
            assert connection.digest == TYPESTORE.hash_rihs01(msgtype)
            assert connection.msgcount == counts_of(written)[topic]
            assert connection.ext.offered_qos_profiles == profiles
            assert connection.ext.serialization_format == 'cdr'
        read = [(c.topic, stamp, bytes(raw)) for c, stamp, raw in reader.messages()]
    assert sorted(read) == sorted(written)
    assert [stamp for _, stamp, _ in read] == sorted(stamps)  # time-ordered across chunks


def _footer(path: Path):
    data = path.read_bytes()
    assert data[-8:] == b'\x89MCAP0\r\n'
    opcode, length, summary_start, summary_offset_start, summary_crc = struct.unpack(
        '<BQQQI', data[-8 - 29:-8])
    assert (opcode, length) == (0x02, 20)
    return data, summary_start, summary_offset_start, summary_crc


def test_mcap_summary_crc_and_chunk_crcs(bag):
    from mcap.reader import make_reader
    from mcap.records import Chunk, DataEnd
    from mcap.stream_reader import StreamReader

    path, _, written = bag
    mcap_file = path / 'bag.mcap'
    data, summary_start, _, summary_crc = _footer(mcap_file)
    assert summary_start > 0 and summary_crc != 0
    # Footer CRC: the summary section plus the footer fields before the CRC (MCAP spec).
    assert zlib.crc32(data[summary_start:-8 - 4]) == summary_crc

    # A streaming pass validates every chunk CRC and the data section CRC.
    chunks, data_end = [], None
    with open(mcap_file, 'rb') as handle:
        for record in StreamReader(handle, skip_magic=False, emit_chunks=True, validate_crcs=True).records:
            if isinstance(record, Chunk):
                chunks.append(record)
            elif isinstance(record, DataEnd):
                data_end = record
    assert len(chunks) > 3 and all(chunk.uncompressed_crc != 0 for chunk in chunks)
    assert data_end is not None and data_end.data_section_crc != 0

    with open(mcap_file, 'rb') as handle:
        reader = make_reader(handle, validate_crcs=True)
        header = reader.get_header()
        assert header.profile == 'ros2' and header.library == LIBRARY
        summary = reader.get_summary()
        assert summary is not None
        statistics = summary.statistics
        stamps = [stamp for _, stamp, _ in written]
        assert statistics.message_count == len(written)
        assert (statistics.message_start_time, statistics.message_end_time) == (min(stamps), max(stamps))
        assert statistics.channel_count == len(TOPICS) and statistics.schema_count == 3
        assert statistics.metadata_count == 1 and statistics.chunk_count == len(chunks)
        counts = counts_of(written)
        assert {summary.channels[cid].topic: n for cid, n in statistics.channel_message_counts.items()} == counts
        # Every message, in log-time order, through the message indexes (chunk CRCs checked).
        indexed = [(channel.topic, message.log_time, bytes(message.data))
                   for _, channel, message in reader.iter_messages(log_time_order=True)]
    assert sorted(indexed) == sorted(written)
    assert [stamp for _, stamp, _ in indexed] == sorted(stamps)


def test_chunk_time_ranges_are_min_and_max_of_out_of_order_messages(bag):
    from mcap.reader import make_reader
    from mcap.stream_reader import breakup_chunk
    from mcap.records import Chunk, Message

    path, _, _ = bag
    with open(path / 'bag.mcap', 'rb') as handle:
        summary = make_reader(handle).get_summary()
        backwards = 0
        for index in summary.chunk_indexes:
            handle.seek(index.chunk_start_offset + 9)  # opcode + length
            chunk = Chunk.read(_Stream(handle.read(index.chunk_length - 9)))
            times = [r.log_time for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Message)]
            assert (index.message_start_time, index.message_end_time) == (min(times), max(times))
            assert (chunk.message_start_time, chunk.message_end_time) == (min(times), max(times))
            backwards += any(later < earlier for earlier, later in zip(times, times[1:]))
    assert backwards > 0, 'the schedule must put out-of-order log times into some chunk'


class _Stream:
    """mcap's ReadDataStream over bytes (Chunk.read takes one)."""

    def __new__(cls, payload: bytes):
        from io import BytesIO
        from mcap.data_stream import ReadDataStream
        return ReadDataStream(BytesIO(payload))


def test_schemas_channels_and_rosbag2_metadata_record(bag):
    from mcap.reader import make_reader

    path, _, written = bag
    with open(path / 'bag.mcap', 'rb') as handle:
        reader = make_reader(handle, validate_crcs=True)
        summary = reader.get_summary()
        schemas = {schema.name: schema for schema in summary.schemas.values()}
        assert set(schemas) == {JOINT_STATE, FLOAT64, STRING}
        for msgtype, schema in schemas.items():
            assert schema.encoding == 'ros2msg'
            assert schema.data.decode() == definition(msgtype)[0]
        assert {c.topic for c in summary.channels.values()} == set(TOPICS)
        for channel in summary.channels.values():
            msgtype, profiles = TOPICS[channel.topic]
            assert channel.message_encoding == 'cdr'
            assert summary.schemas[channel.schema_id].name == msgtype
            assert set(channel.metadata) == {'offered_qos_profiles', 'topic_type_hash'}
            assert channel.metadata['topic_type_hash'] == TYPESTORE.hash_rihs01(msgtype)
            assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
            assert parse_qos(channel.metadata['offered_qos_profiles']) == profiles
            assert channel.metadata['offered_qos_profiles'] == qos_profiles_yaml(profiles)
            assert list(yaml.safe_load(channel.metadata['offered_qos_profiles'])[0]) == ROSBAG2_QOS_KEYS
        records = list(reader.iter_metadata())
    assert [record.name for record in records] == [METADATA_RECORD_NAME]
    (record,) = records
    assert set(record.metadata) == {'serialized_metadata'}  # rosbag2 Jazzy: ros_distro inside it
    serialized = yaml.safe_load(record.metadata['serialized_metadata'])
    assert serialized['ros_distro'] == 'jazzy'
    assert serialized['version'] == 9 and serialized['message_count'] == len(written)
    on_disk = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert serialized == on_disk


def test_mcap_ros2_decoder_decodes_every_message(bag):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path, _, written = bag
    expected = {(topic, stamp): value for topic, stamp, value in schedule()}
    decoded_count = 0
    with open(path / 'bag.mcap', 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()], validate_crcs=True)
        for _, channel, message, decoded in reader.iter_decoded_messages():
            value = expected[(channel.topic, message.log_time)]
            if channel.topic == '/joint_states':
                assert list(decoded.name) == ['j1', 'j2']
                assert list(decoded.position) == [value, -value]
                assert decoded.header.stamp.sec * 1_000_000_000 + decoded.header.stamp.nanosec == message.log_time
            elif channel.topic == '/ehra/run_info':
                assert decoded.data == f'run {value}'
            else:
                assert decoded.data == value
            assert message.publish_time == message.log_time
            decoded_count += 1
    assert decoded_count == len(written)


def test_metadata_yaml_v9(bag):
    path, _, written = bag
    info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert list(info) == ['version', 'storage_identifier', 'duration', 'starting_time', 'message_count',
                          'topics_with_message_count', 'compression_format', 'compression_mode',
                          'relative_file_paths', 'files', 'custom_data', 'ros_distro']
    stamps = [stamp for _, stamp, _ in written]
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'
    assert info['duration'] == {'nanoseconds': max(stamps) - min(stamps)}
    assert info['starting_time'] == {'nanoseconds_since_epoch': min(stamps)}
    assert info['message_count'] == len(written)
    assert (info['compression_format'], info['compression_mode']) == ('', '')
    assert info['relative_file_paths'] == ['bag.mcap']
    assert info['files'] == [{'path': 'bag.mcap', 'starting_time': {'nanoseconds_since_epoch': min(stamps)},
                              'duration': {'nanoseconds': max(stamps) - min(stamps)},
                              'message_count': len(written)}]
    assert info['custom_data'] == {'ehra.run_label': 'unit test: a "quoted" label'}
    counts = counts_of(written)
    assert [t['topic_metadata']['name'] for t in info['topics_with_message_count']] == list(TOPICS)
    for entry in info['topics_with_message_count']:
        meta = entry['topic_metadata']
        msgtype, profiles = TOPICS[meta['name']]
        assert list(meta) == ['name', 'type', 'serialization_format', 'offered_qos_profiles',
                              'type_description_hash']
        assert meta['type'] == msgtype and meta['serialization_format'] == 'cdr'
        assert meta['type_description_hash'] == TYPESTORE.hash_rihs01(msgtype)
        assert isinstance(meta['offered_qos_profiles'], list)  # v9: a YAML list, not a string
        assert [list(p) for p in meta['offered_qos_profiles']] == [ROSBAG2_QOS_KEYS] * len(profiles)
        assert parse_qos(meta['offered_qos_profiles']) == profiles
        assert meta['offered_qos_profiles'][0]['history'] == 'keep_last'
        assert entry['message_count'] == counts[meta['name']]
    assert 'unknown' not in (path / 'metadata.yaml').read_text()


def _stream_messages(mcap_file: Path):
    """(messages [(channel topic, log time, bytes)], error) as a streaming reader gets them."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    channels, messages, error = {}, [], None
    with open(mcap_file, 'rb') as handle:
        try:
            for record in StreamReader(handle, skip_magic=False, validate_crcs=True).records:
                if isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    messages.append((channels[record.channel_id].topic, record.log_time, bytes(record.data)))
        except (McapError, EOFError) as exc:
            error = exc
    return channels, messages, error


def test_killed_writer_leaves_the_flushed_messages_readable(tmp_path):
    path = tmp_path / 'killed'
    writer, channels, written = write_bag(path, chunk_size=1 << 20, flush_every=10**9)  # no flush yet
    writer.flush_chunk()
    size_at_flush = writer.mcap_path.stat().st_size
    killed = shutil.copyfile(writer.mcap_path, tmp_path / 'killed_at_flush.mcap')  # "SIGKILL" here
    # After the kill point: more messages, held in memory, partly on disk (a torn chunk).
    msgdef, rihs01 = definition(FLOAT64)
    late = writer.add_connection('/ehra/late', FLOAT64, msgdef, rihs01, [qos()])
    for k in range(50):
        writer.write(late, 2_000_000_000 + k, bytes(TYPESTORE.serialize_cdr(TYPESTORE.types[FLOAT64](data=k), FLOAT64)))
    writer.flush_chunk()
    torn = tmp_path / 'torn.mcap'
    torn.write_bytes(writer.mcap_path.read_bytes()[:size_at_flush + 300])
    assert not (path / 'metadata.yaml').exists()  # only a clean close writes it
    writer.close()

    channels_seen, messages, _ = _stream_messages(killed)
    assert messages == written   # all of them, in write order, no summary needed
    for channel in channels_seen.values():
        assert channel.metadata['topic_type_hash'] == TYPESTORE.hash_rihs01(TOPICS[channel.topic][0])
        assert parse_qos(channel.metadata['offered_qos_profiles']) == TOPICS[channel.topic][1]

    _, torn_messages, error = _stream_messages(torn)
    assert torn_messages == written and error is not None  # the torn chunk is dropped, cleanly

    # ehra bag reindex reads it the same way.
    from ehra_ros.offline.bag_tools import read_unclosed_mcap
    _, unclosed_channels, unclosed, truncated = read_unclosed_mcap(torn)
    assert [(unclosed_channels[cid].topic, t, d) for cid, t, d in unclosed] == written
    assert truncated > 0


def test_existing_directory_is_refused(tmp_path):
    existing = tmp_path / 'existing'
    existing.mkdir()
    (existing / 'keep.txt').write_text('keep')
    with pytest.raises(FileExistsError):
        BagWriter(existing)
    assert sorted(p.name for p in existing.iterdir()) == ['keep.txt']
    a_file = tmp_path / 'a_file'
    a_file.write_text('x')
    with pytest.raises(FileExistsError):
        BagWriter(a_file)
    with pytest.raises(ValueError):
        BagWriter(tmp_path / 'bad_compression', compression='bz2')
    assert not (tmp_path / 'bad_compression').exists()


def test_close_is_idempotent_and_closes_the_api(tmp_path):
    writer, channels, written = write_bag(tmp_path / 'bag')
    writer.close()
    first = (tmp_path / 'bag' / 'bag.mcap').read_bytes()
    writer.close()
    writer.flush_chunk()  # a late timer after finalize: no-op
    assert (tmp_path / 'bag' / 'bag.mcap').read_bytes() == first
    assert writer.closed and writer.message_count == len(written)
    assert writer.message_counts == counts_of(written)
    with pytest.raises(RuntimeError):
        writer.write(channels['/ehra/a'], 1, b'\x00\x01\x00\x00' + bytes(8))
    with pytest.raises(RuntimeError):
        writer.set_custom_data('k', 'v')


def test_api_errors(tmp_path):
    writer = BagWriter(tmp_path / 'bag')
    msgdef, rihs01 = definition(FLOAT64)
    channel = writer.add_connection('/x', FLOAT64, msgdef, rihs01, [qos()])
    with pytest.raises(ValueError):
        writer.add_connection('/x', FLOAT64, msgdef, rihs01, [qos()])
    with pytest.raises(KeyError):
        writer.write(channel + 1, 0, b'')
    with pytest.raises(ValueError):
        writer.write(channel, -1, b'')
    with pytest.raises(TypeError):
        writer.set_custom_data('counts', {'a': 1})
    writer.close()


def test_empty_bag_as_rosbag2_writes_it(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / 'empty'
    writer = BagWriter(path)
    msgdef, rihs01 = definition(FLOAT64)
    writer.add_connection('/ehra/a', FLOAT64, msgdef, rihs01, [])
    writer.close()
    info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == 0 and info['duration'] == {'nanoseconds': 0}
    assert info['starting_time'] == {'nanoseconds_since_epoch': 2**63 - 1}  # rosbag2: nanoseconds::max
    assert info['custom_data'] is None
    assert info['topics_with_message_count'][0]['topic_metadata']['offered_qos_profiles'] == []
    with Reader(path) as reader:
        assert reader.message_count == 0 and [c.topic for c in reader.connections] == ['/ehra/a']
        assert list(reader.messages()) == []
    with open(path / 'empty.mcap', 'rb') as handle:
        summary = make_reader(handle, validate_crcs=True).get_summary()
    assert summary.statistics.message_count == 0
    assert [c.metadata['offered_qos_profiles'] for c in summary.channels.values()] == ['[]']


@pytest.mark.parametrize('compression', ['zstd', 'lz4'])
def test_compressed_chunks(tmp_path, compression):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = tmp_path / compression
    writer, _, written = write_bag(path, compression=compression, chunk_size=4096)
    writer.close()
    with open(path / f'{compression}.mcap', 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()], validate_crcs=True)
        assert {index.compression for index in reader.get_summary().chunk_indexes} == {compression}
        assert sum(1 for _ in reader.iter_decoded_messages()) == len(written)
    if compression == 'zstd':  # rosbags reads zstd (and uncompressed) MCAP chunks
        with Reader(path) as bag_reader:
            assert sorted((c.topic, t, bytes(d)) for c, t, d in bag_reader.messages()) == sorted(written)


def test_chunk_flush_resolution():
    """The one place that may use mcap internals: public flush() first, the private chunk
    finalizer on an old mcap, else no early chunk (the writer then sets a warning flag)."""
    calls = []

    class Stream:
        def flush(self):
            calls.append('stream.flush')

    class Public:
        def flush(self):
            calls.append('flush')

    class Old:
        def _Writer__finalize_chunk(self):
            calls.append('finalize')

    _resolve_chunk_flush(Public(), Stream())()
    _resolve_chunk_flush(Old(), Stream())()
    assert calls == ['flush', 'finalize', 'stream.flush']
    assert _resolve_chunk_flush(object(), Stream()) is None


def test_no_early_chunk_flush_sets_the_warning_flag(tmp_path, monkeypatch):
    import ehra_ros.offline.bag_writer as bag_writer

    monkeypatch.setattr(bag_writer, '_resolve_chunk_flush', lambda writer, stream: None)
    with pytest.warns(RuntimeWarning, match='chunk'):
        writer = BagWriter(tmp_path / 'bag')
    assert writer.can_flush_chunks is False and writer.flush_warning
    msgdef, rihs01 = definition(FLOAT64)
    channel = writer.add_connection('/x', FLOAT64, msgdef, rihs01, [qos()])
    writer.write(channel, 5, bytes(TYPESTORE.serialize_cdr(TYPESTORE.types[FLOAT64](data=1.0), FLOAT64)))
    writer.flush_chunk()  # only flushes the file
    writer.close()
    with Reader(tmp_path / 'bag') as reader:
        assert [t for _, t, _ in reader.messages()] == [5]


def test_out_of_order_within_one_topic_is_still_read_in_time_order(tmp_path):
    """Sample-time stamps may even go back within a topic: both readers still sort by time."""
    from mcap.reader import make_reader

    writer = BagWriter(tmp_path / 'b', chunk_size=200)
    x = writer.add_connection('/x', FLOAT64, *definition(FLOAT64), [qos()])
    y = writer.add_connection('/y', FLOAT64, *definition(FLOAT64), [qos()])
    stamps = [s * 1000 + i for i, s in enumerate([5, 3, 9, 1, 7, 2, 8, 4, 6, 0] * 3)]
    for i, stamp in enumerate(stamps):
        raw = bytes(TYPESTORE.serialize_cdr(TYPESTORE.types[FLOAT64](data=float(i)), FLOAT64))
        writer.write(x if i % 2 else y, stamp, raw)
    writer.close()
    with Reader(tmp_path / 'b') as reader:
        assert [t for _, t, _ in reader.messages()] == sorted(stamps)
        assert reader.start_time == min(stamps) and reader.end_time == max(stamps) + 1
    with open(tmp_path / 'b' / 'b.mcap', 'rb') as handle:
        reader = make_reader(handle, validate_crcs=True)
        assert [m.log_time for _, _, m in reader.iter_messages(log_time_order=True)] == sorted(stamps)
