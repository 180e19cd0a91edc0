"""A rosbag2 bag writer (MCAP storage, format version 9) that writes what rosbag2 Jazzy writes.

Pure Python on the ``mcap`` package's :class:`mcap.writer.Writer` (no rclpy): the mcap
writer computes the chunk CRCs, the message indexes, the chunk indexes, the statistics and
the summary CRC.  On top of it this module adds what the rosbag2 MCAP storage plugin
(``rosbag2_storage_mcap/src/mcap_storage.cpp``, branch jazzy) and rosbag2's metadata
(``rosbag2_storage/include/rosbag2_storage/yaml.hpp``, ``metadata_io.cpp``,
``rosbag2_cpp/.../sequential_writer.cpp``) put into a bag:

* MCAP header profile ``ros2``;
* one schema per message type, encoding ``ros2msg`` (``ros2idl`` for an IDL definition),
  data = the full message definition text with its dependencies;
* one channel per topic, message encoding = the serialization format (``cdr``), channel
  metadata ``offered_qos_profiles`` (the QoS list as a YAML string, v9 form) and
  ``topic_type_hash`` (the RIHS01 type description hash);
* messages with log time = the recorder's stamp, publish time (log time if not given),
  sequence 0;
* on close a metadata record named ``rosbag2`` whose one key ``serialized_metadata`` is the
  bag metadata as YAML (the ``rosbag2_bagfile_information`` mapping of ``metadata.yaml``,
  which carries ``ros_distro: jazzy``), then the summary, then ``metadata.yaml`` (v9).

Deliberate differences from rosbag2 (all still read by rosbag2, rosbags, mcap and Foxglove):

* File name: ``<bag dir name>.mcap`` (as rosbags names it, and as ``ehra_ros.offline.bag_tools``
  and the tests expect), not rosbag2's ``<bag dir name>_0.mcap``.  Every reader, rosbag2's
  own included, opens the file named in ``metadata.yaml``'s ``relative_file_paths``.
* Chunk CRCs are computed (rosbag2 sets ``noChunkCRC = true``) and so is the data section
  CRC (libmcap's ``enableDataCRC`` defaults to false): a reader can check every byte.
* The library string names this writer and mcap-python instead of ``libmcap <version>``.
* rosbag2 writes the ``rosbag2`` metadata record twice (once at open with no topics, once at
  close); this writer writes it once, at close, so no reader can take the empty one.
* ``duration`` is max - min log time even when messages arrive out of order (rosbag2's
  SequentialWriter updates ``duration`` incrementally against the running start and can
  under-report it then).
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from io import StringIO
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Optional, Sequence

from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

if TYPE_CHECKING:
    from rosbags.interfaces import Qos

#: rosbag2 metadata format version written (Jazzy's ``BagMetadata::version``).
ROSBAG2_VERSION = 9
#: ``ros_distro`` written to metadata.yaml and the ``rosbag2`` metadata record.
ROS_DISTRO = 'jazzy'
STORAGE_IDENTIFIER = 'mcap'
MCAP_PROFILE = 'ros2'
#: Name of the MCAP metadata record that carries the serialized bag metadata.
METADATA_RECORD_NAME = 'rosbag2'
#: rosbag2's ``starting_time`` of a bag without messages (``std::chrono::nanoseconds::max()``).
NO_MESSAGES_STARTING_TIME_NS = 2**63 - 1
#: A message definition in IDL form starts like this (rosbag2 then uses encoding ``ros2idl``).
_IDL_PREFIX = '=' * 80 + '\nIDL: '

_COMPRESSION = {'': CompressionType.NONE, 'none': CompressionType.NONE,
                'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4}


def _package_version(name: str) -> str:
    try:
        return version(name)
    except PackageNotFoundError:
        return '0'


#: MCAP header ``library`` (free-form, for debugging): this writer, on mcap-python.
LIBRARY = f"ehra_ros.offline.bag_writer (mcap-python {_package_version('mcap')})"


def _yaml_dump(data: Any) -> str:
    """YAML text of ``data`` in block style, keys in insertion order (as rosbag2's yaml-cpp
    writes them), lines never wrapped (ruamel, the YAML library rosbags writes with)."""
    from ruamel.yaml import YAML

    yaml = YAML(typ='safe', pure=True)
    yaml.default_flow_style = False
    yaml.width = 2**30
    yaml.representer.sort_base_mapping_type_on_output = False
    stream = StringIO()
    yaml.dump(data, stream)
    return stream.getvalue()


def qos_profiles_v9(profiles: Sequence['Qos']) -> list:
    """The v9 ``offered_qos_profiles`` list (policy names, not numbers), by rosbags' own
    serializer; its keys are in rosbag2's order (history, depth, reliability, ...)."""
    from rosbags.rosbag2.metadata import dump_qos_v9

    return dump_qos_v9(list(profiles))


def qos_profiles_yaml(profiles: Sequence['Qos']) -> str:
    """``offered_qos_profiles`` as the YAML string rosbag2 stores in MCAP channel metadata
    (``serialize_rclcpp_qos_vector(profiles, 9)``; ``[]`` for no profile)."""
    return _yaml_dump(qos_profiles_v9(profiles)).strip()


@dataclass
class _Topic:
    name: str
    msgtype: str
    serialization_format: str
    offered_qos_profiles: list
    type_description_hash: str
    message_count: int = 0


@dataclass
class _TimeRange:
    start_ns: int = NO_MESSAGES_STARTING_TIME_NS
    end_ns: int = 0
    count: int = 0

    def add(self, stamp_ns: int) -> None:
        self.start_ns = min(self.start_ns, stamp_ns)
        self.end_ns = max(self.end_ns, stamp_ns)
        self.count += 1

    @property
    def duration_ns(self) -> int:
        return self.end_ns - self.start_ns if self.count else 0


def _resolve_chunk_flush(writer: McapWriter, stream) -> Optional[Callable[[], None]]:
    """How to end the pending chunk and push the file to the OS, for this mcap version.

    The ONE place that may touch mcap internals.  mcap-python >= 1.2 has the public
    ``Writer.flush()`` (finish the chunk in progress, write it with its message indexes,
    flush the stream).  Older versions only have the private, name-mangled
    ``Writer.__finalize_chunk``: used then, because without it a chunk is written only once
    it exceeds ``chunk_size``, so a SIGKILLed recorder would lose up to a whole chunk.
    None: neither exists (chunks then reach the file only when full).
    """
    public = getattr(writer, 'flush', None)
    if callable(public):
        return public
    private = getattr(writer, '_Writer__finalize_chunk', None)  # private API: see docstring
    if callable(private):
        def flush() -> None:
            private()
            stream.flush()
        return flush
    return None


class BagWriter:
    """Write one rosbag2 bag: ``<path>/metadata.yaml`` + ``<path>/<path.name>.mcap``.

    Not thread-safe: call it from one thread (the recorder's executor).

    Args:
        path: bag directory to create; it must not exist (FileExistsError).
        chunk_size: a chunk is written once its uncompressed records exceed this [bytes].
        compression: chunk compression, ``''`` (none, rosbag2's default), ``'zstd'`` or
            ``'lz4'``.  It is MCAP storage-level compression, so metadata.yaml says
            ``compression_format: ''`` / ``compression_mode: ''`` as rosbag2 does then.
    """

    def __init__(self, path: Path, *, chunk_size: int = 1 << 20, compression: str = ''):
        try:
            compression_type = _COMPRESSION[compression.lower()]
        except KeyError:
            raise ValueError(f'unknown MCAP chunk compression {compression!r}; '
                             f'expected one of {sorted(_COMPRESSION)}') from None
        if chunk_size <= 0:
            raise ValueError(f'chunk_size must be > 0, not {chunk_size}')
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f'bag directory {self.path} already exists; not overwriting it')
        self.path.mkdir(mode=0o755, parents=True)  # FileExistsError if created meanwhile
        self.mcap_path = self.path / f'{self.path.name}.mcap'
        self.metadata_path = self.path / 'metadata.yaml'
        self._stream = open(self.mcap_path, 'xb')
        try:
            self._writer = McapWriter(
                self._stream, chunk_size=chunk_size, compression=compression_type,
                index_types=IndexType.ALL, repeat_channels=True, repeat_schemas=True,
                use_chunking=True, use_statistics=True, use_summary_offsets=True,
                enable_crcs=True, enable_data_crcs=True)
            self._writer.start(profile=MCAP_PROFILE, library=LIBRARY)
        except BaseException:
            self._stream.close()
            raise
        self._flush = _resolve_chunk_flush(self._writer, self._stream)
        #: False: this mcap version cannot end a chunk early; flush_chunk() then only flushes
        #: the file, and a SIGKILL loses the pending (up to ``chunk_size``) chunk.
        self.can_flush_chunks = self._flush is not None
        self.flush_warning: Optional[str] = None
        if not self.can_flush_chunks:
            self.flush_warning = ('mcap.writer.Writer has neither flush() nor a chunk finalizer: '
                                  'chunks reach the file only when they exceed chunk_size')
            warnings.warn(self.flush_warning, RuntimeWarning, stacklevel=2)
        self._schema_ids: dict[str, int] = {}
        self._topics: dict[int, _Topic] = {}       # channel id -> topic
        self._channel_ids: dict[str, int] = {}     # topic name -> channel id
        self._custom_data: dict[str, str] = {}
        self._times = _TimeRange()
        self._closed = False

    # ------------------------------------------------------------------ writing
    def add_connection(self, topic: str, msgtype: str, msgdef: str, rihs01: str,
                       offered_qos_profiles: Sequence['Qos'],
                       serialization_format: str = 'cdr') -> int:
        """Register a topic; returns its MCAP channel id (for :meth:`write`).

        The schema (``msgdef``, ros2msg text with dependencies) is registered once per
        type; a later topic of the same type reuses it, as rosbag2 does.  ``rihs01`` is
        stored as channel metadata ``topic_type_hash`` and as the topic's
        ``type_description_hash`` in metadata.yaml.
        """
        self._check_open()
        if topic in self._channel_ids:
            raise ValueError(f'topic {topic} was already added (channel {self._channel_ids[topic]})')
        profiles = list(offered_qos_profiles)
        schema_id = self._schema_ids.get(msgtype)
        if schema_id is None:
            encoding = 'ros2idl' if msgdef.startswith(_IDL_PREFIX) else 'ros2msg'
            schema_id = self._writer.register_schema(name=msgtype, encoding=encoding,
                                                     data=msgdef.encode('utf-8'))
            self._schema_ids[msgtype] = schema_id
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding=serialization_format, schema_id=schema_id,
            metadata={'offered_qos_profiles': qos_profiles_yaml(profiles),
                      'topic_type_hash': rihs01})
        self._topics[channel_id] = _Topic(topic, msgtype, serialization_format, profiles, rihs01)
        self._channel_ids[topic] = channel_id
        return channel_id

    def write(self, channel_id: int, log_time_ns: int, raw: bytes,
              publish_time_ns: Optional[int] = None) -> None:
        """Append one serialized message (written untouched) with its log time [ns].

        Log times may go back across topics (the chunk and file time ranges are min/max;
        readers order by the message indexes).  ``publish_time_ns`` defaults to the log time.
        """
        self._check_open()
        topic = self._topics.get(channel_id)
        if topic is None:
            raise KeyError(f'unknown channel id {channel_id}; add_connection() returns the ids')
        log_time_ns = int(log_time_ns)
        publish_time_ns = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        if log_time_ns < 0 or publish_time_ns < 0:
            raise ValueError(f'{topic.name}: negative timestamp {log_time_ns} / {publish_time_ns} ns')
        self._writer.add_message(channel_id=channel_id, log_time=log_time_ns, data=raw,
                                 publish_time=publish_time_ns, sequence=0)
        topic.message_count += 1
        self._times.add(log_time_ns)

    def flush_chunk(self) -> None:
        """End the pending chunk (if it holds a message) and flush the file to the OS.

        After this a SIGKILL leaves a file that a streaming MCAP reader (mcap's StreamReader,
        ``ehra bag reindex``) reads up to here; only a clean :meth:`close` adds the summary
        and metadata.yaml.  No fsync (a killed process does not lose what the OS holds).
        No-op once closed.
        """
        if self._closed:
            return
        if self._flush is not None:
            self._flush()
        else:
            self._stream.flush()

    def set_custom_data(self, key: str, value: str) -> None:
        """Set ``custom_data[key] = value`` of metadata.yaml (strings only, as rosbag2)."""
        self._check_open()
        if not isinstance(key, str) or not isinstance(value, str):
            raise TypeError(f'custom_data takes str keys and values, not {key!r}: {value!r}')
        self._custom_data[key] = value

    # ------------------------------------------------------------------ closing
    def close(self) -> None:
        """Write the ``rosbag2`` metadata record, the MCAP summary (with CRC) and footer,
        then metadata.yaml (last: its presence means the bag was closed).  Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._flush_pending_chunk()
            metadata = self.bagfile_information()
            self._writer.add_metadata(METADATA_RECORD_NAME,
                                      {'serialized_metadata': _yaml_dump(metadata)})
            self._writer.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
        finally:
            self._stream.close()
        text = _yaml_dump({'rosbag2_bagfile_information': metadata})
        tmp = self.metadata_path.with_name(self.metadata_path.name + '.tmp')
        tmp.write_text(text, encoding='utf-8')
        os.replace(tmp, self.metadata_path)

    def _flush_pending_chunk(self) -> None:
        # The last chunk goes before the metadata record (mcap's add_metadata writes the
        # record at once, while the chunk in progress would only be written by finish()).
        if self._flush is not None:
            self._flush()

    def bagfile_information(self) -> dict:
        """The ``rosbag2_bagfile_information`` mapping (v9 fields in rosbag2's order)."""
        start, duration, count = (self._times.start_ns, self._times.duration_ns,
                                  self._times.count)
        return {
            'version': ROSBAG2_VERSION,
            'storage_identifier': STORAGE_IDENTIFIER,
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': count,
            'topics_with_message_count': [
                {'topic_metadata': {
                    'name': topic.name,
                    'type': topic.msgtype,
                    'serialization_format': topic.serialization_format,
                    'offered_qos_profiles': qos_profiles_v9(topic.offered_qos_profiles),
                    'type_description_hash': topic.type_description_hash},
                 'message_count': topic.message_count}
                for topic in self._topics.values()],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [self.mcap_path.name],
            'files': [{'path': self.mcap_path.name,
                       'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration},
                       'message_count': count}],
            'custom_data': dict(self._custom_data) or None,  # rosbag2: `~` when empty
            'ros_distro': ROS_DISTRO,
        }

    # ------------------------------------------------------------------ state
    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def message_count(self) -> int:
        return self._times.count

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        return {topic.name: topic.message_count for topic in self._topics.values()}

    def channel_id(self, topic: str) -> Optional[int]:
        return self._channel_ids.get(topic)

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f'bag {self.path} is closed')

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()  # also on an error: keep what was recorded, as a complete bag


__all__ = ['BagWriter', 'LIBRARY', 'METADATA_RECORD_NAME', 'ROS_DISTRO', 'ROSBAG2_VERSION',
           'qos_profiles_yaml', 'qos_profiles_v9']
