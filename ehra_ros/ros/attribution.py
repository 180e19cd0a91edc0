"""Which recorded samples of a loop topic can be told to be its producer's (ROS-free).

The recorder takes each loop topic through one plain subscription, which gives no publisher
per sample (rclpy 7.1 drops the GID).  It polls the graph every ``discovery_period_s``; a
second publisher it sees there starts a per-sample-GID copy of the foreign samples
(``publisher_identity``), effective only once that subscription has matched the newcomer.
Samples taken between the last poll that saw one publisher and that moment cannot be told
apart: a DDS reader gets a writer's samples only once it has matched that writer, which the
graph shows as soon (so nothing taken before a one-publisher poll is foreign), but a sample
taken after it may already be.  :class:`LoopTopicAttribution` follows one topic through

* ``clean``: at most one publisher at every poll so far.  The samples taken since the last
  poll are held, cleared by the next poll that still sees one publisher;
* ``unattributed``: a poll saw several.  The held samples, and every sample taken from then
  on, are handed to ``mark_unattributed`` (the recorder copies them beside the topic, so the
  analysis leaves them out), until the plain subscription takes a sample the GID copy has
  already copied as foreign: from then on every foreign sample is copied as it comes;
* ``attributed``: nothing more to do here.

Where no GID copy can be made (the rcl libraries are missing, the producer cannot be told
apart) the topic stays ``unattributed`` to the run's end: none of its later samples is
attributable, which is the truth.
"""
from __future__ import annotations

from typing import Callable, Iterable, Optional

CLEAN, UNATTRIBUTED, ATTRIBUTED = 'clean', 'unattributed', 'attributed'


class LoopTopicAttribution:
    """One loop topic's attribution state (see the module).

    Parameters
    ----------
    mark_unattributed:
        ``(log_time_ns, raw)`` -> None, for each sample that cannot be attributed.
    """

    def __init__(self, mark_unattributed: Callable[[int, bytes], None]):
        self.mark_unattributed = mark_unattributed
        self.state = CLEAN
        self.sole_publisher: Optional[bytes] = None   # GID of the one publisher at the last poll
        self.unattributed = 0
        self._held: list[tuple[int, bytes]] = []
        self._copied_foreign: set[bytes] = set()

    def on_sample(self, log_time_ns: int, raw: bytes) -> None:
        """A sample the plain subscription took (and the recorder wrote to the topic)."""
        if self.state == CLEAN:
            self._held.append((log_time_ns, raw))
        elif self.state == UNATTRIBUTED:
            if self._copied_foreign and bytes(raw) in self._copied_foreign:
                # This foreign sample reached the GID copy first: so did every later one.
                self.state = ATTRIBUTED
                self._copied_foreign.clear()
                return
            self._mark(log_time_ns, raw)

    def on_poll(self, publisher_gids: Iterable[bytes]) -> bool:
        """The publishers a graph poll lists (named or not yet); True the first time they are
        several: the caller then starts the GID copy, if it can."""
        gids = set(publisher_gids)
        if self.state != CLEAN:
            return False
        if len(gids) <= 1:
            self._held.clear()
            if gids:
                self.sole_publisher = next(iter(gids))
            return False
        self.state = UNATTRIBUTED
        held, self._held = self._held, []
        for log_time_ns, raw in held:
            self._mark(log_time_ns, raw)
        return True

    def on_foreign_copy(self, raw: bytes) -> None:
        """A sample the GID copy found to be foreign (and copied)."""
        if self.state == UNATTRIBUTED:
            self._copied_foreign.add(bytes(raw))

    def own_publisher(self, publishers: Iterable[tuple[bytes, str]], producer: str,
                      announced: Iterable[str] = ()) -> Optional[bytes]:
        """The GID of the graph's own publisher among ``publishers`` ((GID, node name) pairs),
        or None if it cannot be told: the one node named ``producer`` (the contract's
        producer, as the plant's GraphIo falls back on), else the one whose node also
        announced itself (``announced``: the node names publishing /ehra/run_info; a user's
        controller has a name of its own), else the topic's only publisher before the others
        came, if it is still there."""
        publishers, announced = list(publishers), set(announced)
        for rule in (lambda name: name == producer, lambda name: name in announced):
            matching = [gid for gid, name in publishers if rule(name)]
            if len(matching) == 1:
                return matching[0]
        return self.sole_publisher if self.sole_publisher in {gid for gid, _ in publishers} else None

    def _mark(self, log_time_ns: int, raw: bytes) -> None:
        self.unattributed += 1
        self.mark_unattributed(log_time_ns, raw)
