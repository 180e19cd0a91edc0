"""What the player needs from a bag, without ROS: topic selection, remapping, QoS and timing.

A bag's message timestamps are the recorder's receive times (for our runs: sim time at
receipt in ns; latched run info is stamped 0).  Playback at ``rate`` publishes message i
at wall time  start + (timestamp_i - timestamp_first) / rate,  in recorded order.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from ..ros import contract


class PlaybackError(ValueError):
    """A bag, topic selection or remapping the player cannot use."""


@dataclass(frozen=True)
class PlayedTopic:
    """One recorded topic as the player publishes it."""
    recorded_name: str
    published_name: str
    msgtype: str
    message_count: int
    reliable: bool
    transient_local: bool
    recorded_depth: int


def parse_remaps(remaps: list[str]) -> dict[str, str]:
    """['/a:=/b', ...] -> {'/a': '/b'}; PlaybackError on a malformed entry."""
    result = {}
    for entry in remaps:
        source, sep, target = entry.partition(':=')
        if not sep or not source.startswith('/') or not target.startswith('/'):
            raise PlaybackError(f"remap entry {entry!r} is not of the form '/from:=/to'")
        result[source] = target
    return result


def played_topics(connections, selected: list[str], excluded: list[str], remaps: dict[str, str]) -> list[PlayedTopic]:
    """The bag connections (rosbags) to play: ``selected`` (empty = all) minus ``excluded``."""
    recorded = {c.topic for c in connections}
    unknown = [t for t in list(selected) + list(excluded) + list(remaps) if t not in recorded]
    if unknown:
        raise PlaybackError(f'topic(s) {", ".join(unknown)} are not in the bag (it has {", ".join(sorted(recorded))})')
    result = []
    for connection in connections:
        topic = connection.topic
        if (selected and topic not in selected) or topic in excluded:
            continue
        profiles = getattr(connection.ext, 'offered_qos_profiles', None) or []
        reliable = not profiles or all(getattr(p.reliability, 'name', '') != 'BEST_EFFORT' for p in profiles)
        transient_local = bool(profiles) and all(getattr(p.durability, 'name', '') == 'TRANSIENT_LOCAL'
                                                 for p in profiles)
        depth = max((int(getattr(p, 'depth', 0) or 0) for p in profiles), default=0)
        result.append(PlayedTopic(topic, remaps.get(topic, topic), connection.msgtype, int(connection.msgcount),
                                  reliable, transient_local, depth))
    return result


def wall_offset_s(timestamp_ns: int, first_timestamp_ns: int, rate: float) -> float:
    """Wall time [s] after the start of playback at which a message is due."""
    return (timestamp_ns - first_timestamp_ns) * 1e-9 / rate


class BagSource:
    """The raw messages of a bag's played topics in recorded order, re-readable for looping."""

    def __init__(self, path: str | Path, selected: list[str], excluded: list[str], remaps: dict[str, str]):
        from rosbags.rosbag2 import Reader

        from .bag_tools import BagToolError, check_bag_directory, one_line, read_metadata

        try:
            self.path = check_bag_directory(path)
            if not (self.path / 'metadata.yaml').exists():
                raise PlaybackError(f'{self.path} is not a closed rosbag2 bag (no metadata.yaml)')
            read_metadata(self.path)
        except BagToolError as exc:
            raise PlaybackError(str(exc)) from None
        self.reader = Reader(self.path)
        try:
            self.reader.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises several types for damaged bags
            raise PlaybackError(f'bag {self.path} cannot be read: {one_line(exc)}') from None
        #: topic -> messages skipped because they do not match the contract (malformed)
        self.malformed: dict[str, int] = {}
        self.topics = played_topics(self.reader.connections, selected, excluded, remaps)
        names = {t.recorded_name for t in self.topics}
        self.connections = [c for c in self.reader.connections if c.topic in names]
        self.first_timestamp_ns = self.reader.start_time
        self.duration_s = (self.reader.end_time - self.reader.start_time) * 1e-9 if self.connections else 0.0

    def messages(self) -> Iterator[tuple[str, int, bytes]]:
        """(recorded topic, timestamp [ns], raw CDR bytes) in recorded order.  A message of a
        contract topic (in its contract type) that does not match the contract is skipped and
        counted in ``malformed``; a bag that cannot be read on raises PlaybackError."""
        from .bag_tools import one_line
        from ..ros.cdr import CdrError
        from ..ros.messages import decode_contract_message

        checked = {c.id: c.topic in contract.BY_NAME and contract.topic(c.topic).msgtype == c.msgtype
                   for c in self.connections}
        if not self.connections:
            return   # (rosbags reads every connection when given none)
        stream = self.reader.messages(connections=self.connections)
        while True:
            try:
                connection, timestamp, raw = next(stream)
            except StopIteration:
                return
            except Exception as exc:  # noqa: BLE001 - a damaged chunk in the middle of the bag
                raise PlaybackError(f'bag {self.path} cannot be read on: {one_line(exc)}') from None
            raw = bytes(raw)
            if checked[connection.id]:
                try:
                    decode_contract_message(connection.topic, raw)
                except CdrError:
                    self.malformed[connection.topic] = self.malformed.get(connection.topic, 0) + 1
                    continue
            yield connection.topic, timestamp, raw

    def close(self) -> None:
        self.reader.close()
