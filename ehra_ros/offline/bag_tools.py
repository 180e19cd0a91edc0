"""Bag maintenance without ROS: recover a bag whose recorder was killed (``ehra bag reindex``).

Why a killed recording is recoverable: the recorder closes the pending MCAP chunk and
flushes the file every ``chunk_flush_period_s`` (1 s by default), so after a SIGKILL the
file holds a valid MCAP header followed by complete chunks, at most one truncated record
at its end, and no summary section and no ``metadata.yaml`` (those are written on a clean
close only).  :func:`reindex_bag` streams the records up to the last complete one and
rewrites a complete rosbag2 bag (MCAP with summary + ``metadata.yaml``):

* the killed file is kept as ``<name>.mcap.unclosed`` next to the recovered ``<name>.mcap``;
* topics, types, message definitions and the offered QoS profiles come from the MCAP
  schema and channel records, log times are kept, messages stay in file order;
* ``metadata.yaml`` is written last (its presence is what "closed" means) and carries the
  marker ``custom_data['ehra.recovered']``, so ``ehra analyze`` reports that the bag was
  recovered from an unclosed recording rather than closed cleanly.

Messages the recorder still held in memory (less than ``chunk_flush_period_s`` of data) are
lost; everything up to the last flushed chunk is kept.
"""
from __future__ import annotations

import json
import os
import shutil
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path

#: ``metadata.yaml`` custom_data keys written by :func:`reindex_bag`.
RECOVERED_KEY = 'ehra.recovered'
RECOVERED_FROM_KEY = 'ehra.recovered_from'
UNCLOSED_SUFFIX = '.unclosed'


class BagToolError(RuntimeError):
    """The bag cannot be read or reindexed (missing, not a bag, garbage metadata, already
    closed, no MCAP data, disk full); the message is one line naming the bag."""


def one_line(error) -> str:
    """An exception's text on one line (YAML and MCAP errors span several)."""
    return ' '.join(str(error).split()) or type(error).__name__


def os_error_text(error: OSError) -> str:
    """'No space left on device' rather than '[Errno 28] ...: path' (the caller names the path)."""
    return error.strerror or one_line(error)


def check_bag_directory(path: str | Path) -> Path:
    """``path`` as a bag directory, or BagToolError saying what it is instead."""
    path = Path(path)
    if not path.exists():
        raise BagToolError(f'bag {path} does not exist')
    if not path.is_dir():
        hint = f' (its bag is the directory {path.parent})' if path.suffix == '.mcap' else ''
        raise BagToolError(f'{path} is a file, not a bag: a bag is a directory holding metadata.yaml and '
                           f'.mcap files{hint}')
    refuse_non_regular_bag_files(path)
    return path


def refuse_non_regular_bag_files(path: Path, names=()) -> None:
    """BagToolError naming the first of the bag's files (metadata.yaml, *.mcap, a reindex's
    original, and ``names``) that is not a regular file: a FIFO would block its reader for
    good, a device stream forever.  Nothing is opened."""
    import stat

    from ..model.input_files import file_kind

    candidates = [p for p in path.iterdir()
                  if p.name == 'metadata.yaml' or p.name.endswith(('.mcap', '.mcap' + UNCLOSED_SUFFIX))]
    candidates += [path / name for name in names]
    for candidate in candidates:
        try:
            mode = candidate.stat().st_mode
        except FileNotFoundError:
            continue   # named by metadata.yaml but absent: the reader says so
        except OSError as exc:
            raise BagToolError(f'bag file {candidate} cannot be read: {os_error_text(exc)}') from None
        if not stat.S_ISREG(mode):
            raise BagToolError(f'bag file {candidate} is {file_kind(mode)}, not a regular file: refused')


def read_metadata(path: str | Path) -> dict:
    """The ``rosbag2_bagfile_information`` mapping of a bag's metadata.yaml, read by the
    project's one YAML loader (size bound, no aliases, duplicate keys refused)."""
    from ..model.parameters import ConfigError
    from ..model.yaml_files import load_yaml_file

    metadata = Path(path) / 'metadata.yaml'
    try:
        info = load_yaml_file(metadata, 'bag metadata')
    except ConfigError as exc:
        raise BagToolError(one_line(exc)) from None
    section = info.get('rosbag2_bagfile_information') if isinstance(info, dict) else None
    if not isinstance(section, dict):
        raise BagToolError(f'bag metadata {metadata} is no rosbag2 metadata (no rosbag2_bagfile_information '
                           'mapping)')
    files = section.get('relative_file_paths')
    if isinstance(files, list):
        refuse_non_regular_bag_files(Path(path), [f for f in files if isinstance(f, str) and '/' not in f])
    return section


@dataclass
class ReindexSummary:
    """What :func:`reindex_bag` recovered."""

    path: Path                      # bag directory
    mcap_path: Path                 # the recovered, complete MCAP file
    unclosed_path: Path             # the killed file, kept
    message_count: int
    counts: dict[str, int] = field(default_factory=dict)   # topic -> messages recovered
    start_ns: int = 0
    end_ns: int = 0
    truncated_bytes: int = 0        # bytes after the last complete record (dropped)

    def format(self) -> str:
        lines = [f'reindexed {self.path}: {self.message_count} messages recovered '
                 f'({(self.end_ns - self.start_ns) / 1e9:.3f} s of log time); '
                 f'{self.truncated_bytes} trailing byte(s) of an incomplete record dropped',
                 f'  unclosed original kept as {self.unclosed_path.name}']
        lines += [f'  {topic}: {count}' for topic, count in sorted(self.counts.items())]
        return '\n'.join(lines)


def _source_mcap(path: Path) -> Path:
    unclosed = sorted(path.glob(f'*.mcap{UNCLOSED_SUFFIX}'))
    if unclosed:  # an earlier reindex stopped after renaming: resume from the original
        return unclosed[0]
    files = sorted(path.glob('*.mcap'))
    if not files:
        raise BagToolError(f'bag {path} holds no .mcap file')
    if len(files) > 1:
        raise BagToolError(f'bag {path} holds {len(files)} .mcap files; expected one')
    return files[0]


def read_unclosed_mcap(mcap_path: Path):
    """(schemas, channels, messages, truncated_bytes) of an MCAP file that may lack its summary.

    ``messages`` is a list of (channel id, log time ns, bytes) in file order, up to the last
    complete record.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas, channels, messages = {}, {}, []
    size = mcap_path.stat().st_size
    with open(mcap_path, 'rb') as handle:
        reader = StreamReader(handle, skip_magic=False, emit_chunks=False, validate_crcs=True)
        good_offset = 0
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    messages.append((record.channel_id, record.log_time, bytes(record.data)))
                good_offset = handle.tell()
        except (McapError, EOFError, ValueError, OSError, struct.error) as exc:  # truncated / torn last record
            if good_offset == 0 and not channels:
                raise BagToolError(f'{mcap_path} is not a readable MCAP file: {exc}') from exc
    return schemas, channels, messages, max(0, size - good_offset)


def _rihs01(typestore, msgtype: str, msgdef: str) -> str:
    from rosbags.typesys import get_types_from_msg

    if msgtype not in typestore.fielddefs:
        try:
            typestore.register(get_types_from_msg(msgdef, msgtype))
        except Exception:  # noqa: BLE001 - definition not parseable: placeholder hash
            return 'RIHS01_' + '0' * 64
    return typestore.hash_rihs01(msgtype)


def reindex_bag(path: str | Path) -> ReindexSummary:
    """Rebuild a complete rosbag2/MCAP bag from the file a killed recorder left behind.

    Raises:
        BagToolError: the bag does not exist, is already closed (``metadata.yaml``
            present), or holds no readable MCAP data.  Nothing is changed then.
    """
    from rosbags.rosbag2.metadata import parse_qos

    from .bag_writer import BagWriter
    from rosbags.typesys import Stores, get_typestore

    path = check_bag_directory(path)
    if (path / 'metadata.yaml').exists():
        raise BagToolError(f'bag {path} is already closed (metadata.yaml present): nothing to reindex')
    source = _source_mcap(path)
    schemas, channels, messages, truncated = read_unclosed_mcap(source)

    staging_root = path.parent / f'.{path.name}.reindex-{os.getpid()}'
    staged = staging_root / path.name
    typestore = get_typestore(Stores.ROS2_JAZZY)
    counts: dict[str, int] = {}
    writer = None
    try:
        if staging_root.exists():
            shutil.rmtree(staging_root)
        staging_root.mkdir()
        writer = BagWriter(staged)
        writer.set_custom_data(RECOVERED_KEY, 'reindexed from an unclosed recording (the recorder did not '
                                              'finish); messages after the last flushed chunk are lost')
        original_name = source.name[:-len(UNCLOSED_SUFFIX)] if source.name.endswith(UNCLOSED_SUFFIX) else source.name
        writer.set_custom_data(RECOVERED_FROM_KEY, original_name + UNCLOSED_SUFFIX)
        writer.set_custom_data('ehra.run_label', path.name)
        # The recorder writes its contract version into metadata.yaml at close only: a killed
        # recording shows it by its topics (contract 2 has the sensor_msgs readings).
        from ..ros import contract

        recorded_topics = {channel.topic for channel in channels.values()}
        version = contract.CONTRACT_VERSION if recorded_topics & set(contract.RAW_SENSOR_TOPICS) else 1
        writer.set_custom_data('ehra.contract_version', str(version))
        connections = {}
        for channel_id, channel in sorted(channels.items()):
            schema = schemas.get(channel.schema_id)
            if schema is None:
                continue
            msgdef = schema.data.decode('utf-8')
            qos = parse_qos(channel.metadata.get('offered_qos_profiles', '')) if channel.metadata else []
            rihs01 = (channel.metadata or {}).get('topic_type_hash') or _rihs01(typestore, schema.name, msgdef)
            connections[channel_id] = (writer.add_connection(
                channel.topic, schema.name, msgdef, rihs01, qos,
                serialization_format=channel.message_encoding or 'cdr'), channel.topic)
            counts[channel.topic] = 0
        for channel_id, log_time, data in messages:
            connection = connections.get(channel_id)
            if connection is None:
                continue
            writer.write(connection[0], log_time, data)
            counts[connection[1]] += 1
        writer.set_custom_data('ehra.message_counts', json.dumps(counts))
        writer.close()
    except OSError as exc:  # disk full, read-only, quota: nothing changed, say what and where
        _abandon(writer, staging_root)
        raise BagToolError(f'cannot write the recovered bag of {path} (staged in {staging_root.parent}): '
                           f'{os_error_text(exc)}; nothing was changed') from None
    except Exception:
        _abandon(writer, staging_root)
        raise

    # Swap in: keep the killed file, move the recovered MCAP, metadata.yaml last.
    unclosed = source if source.name.endswith(UNCLOSED_SUFFIX) else source.with_name(source.name + UNCLOSED_SUFFIX)
    if source != unclosed:
        os.replace(source, unclosed)
    recovered = path / f'{path.name}.mcap'
    os.replace(staged / f'{path.name}.mcap', recovered)
    os.replace(staged / 'metadata.yaml', path / 'metadata.yaml')
    shutil.rmtree(staging_root, ignore_errors=True)
    times = [log_time for channel_id, log_time, _ in messages if channel_id in connections]
    return ReindexSummary(path, recovered, unclosed, sum(counts.values()), counts,
                          min(times, default=0), max(times, default=0), truncated)


def _abandon(writer, staging_root: Path) -> None:
    """Drop a half-written staging copy (its file handle first: a full disk fails the close)."""
    stream = getattr(writer, '_stream', None)
    if stream is not None:
        try:
            stream.close()
        except OSError:
            pass
    shutil.rmtree(staging_root, ignore_errors=True)


def custom_data(metadata: dict) -> dict:
    """The custom_data mapping of :func:`read_metadata`'s result ({} if it has none)."""
    custom = metadata.get('custom_data')
    return custom if isinstance(custom, dict) else {}


def recovery_note(path: str | Path) -> str | None:
    """The recovery marker of a reindexed bag's metadata.yaml, or None for a cleanly closed bag
    (or one whose metadata cannot be read: :func:`read_metadata` says why)."""
    try:
        note = custom_data(read_metadata(path)).get(RECOVERED_KEY)
    except BagToolError:
        return None
    return None if note is None else str(note)


def bag_has_step_data(path: str | Path) -> bool:
    """True if the bag holds any /clock or step-topic message (read tolerant of a missing summary)."""
    from ..ros import contract, contract_v1

    path = Path(path)
    step_topics = {contract.CLOCK, *contract.STEP_TOPICS, *contract_v1.STEP_TOPICS}
    for mcap_path in list(path.glob('*.mcap')) + list(path.glob(f'*.mcap{UNCLOSED_SUFFIX}')):
        try:
            _, channels, messages, _ = read_unclosed_mcap(mcap_path)
        except BagToolError:
            continue
        wanted = {cid for cid, channel in channels.items() if channel.topic in step_topics}
        if any(cid in wanted for cid, _, _ in messages):
            return True
    return False


def remove_if_empty(path: str | Path) -> bool:
    """Delete a bag directory that a failed start-up created, never one holding step data.

    Returns True if ``path`` was removed.  Only files a recorder writes (``*.mcap``,
    ``metadata.yaml``) may be present; anything else keeps the directory.
    """
    path = Path(path)
    if not path.is_dir() or bag_has_step_data(path):
        return False
    if any(p.name != 'metadata.yaml' and not p.name.endswith(('.mcap', '.mcap' + UNCLOSED_SUFFIX))
           for p in path.iterdir()):
        return False
    shutil.rmtree(path)
    return True


def main(argv=None) -> int:
    """``python -m ehra_ros.offline.bag_tools reindex BAG | remove-if-empty BAG`` (used by run_rig.sh)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) != 2 or argv[0] not in ('reindex', 'remove-if-empty'):
        print('usage: python -m ehra_ros.offline.bag_tools reindex|remove-if-empty BAG', file=sys.stderr)
        return 2
    command, bag = argv
    if command == 'remove-if-empty':
        removed = remove_if_empty(bag)
        print(f'removed {bag} (no step data)' if removed else f'kept {bag}')
        return 0
    return reindex_command(bag)


def reindex_command(bag: str) -> int:
    """``ehra bag reindex BAG``: the summary, or one error line and status 1 (never a traceback)."""
    try:
        print(reindex_bag(bag).format())
    except BagToolError as exc:
        print(f'ehra bag reindex: error: {exc}', file=sys.stderr)
        return 1
    except OSError as exc:
        print(f'ehra bag reindex: error: {bag}: {os_error_text(exc)}', file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - a damaged file the MCAP reader did not expect
        print(f'ehra bag reindex: error: {bag} cannot be reindexed: {type(exc).__name__}: {one_line(exc)}',
              file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
