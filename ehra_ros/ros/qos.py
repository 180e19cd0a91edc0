"""The graph's QoS profiles, by the names the contract table uses (``contract.QOS_*``)."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

def _reliable_qos(depth: int, durability: DurabilityPolicy = DurabilityPolicy.VOLATILE) -> QoSProfile:
    """Reliable, keep-last ``depth``: the shape of every profile below."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=durability)


#: Step topics (sensors, commands, estimates, truth): reliable, keep-last 10000.  The
#: lockstep consumers never hold more than one sample, but the recorder may lag the
#: graph; a reliable keep-last writer overwrites samples a reader has not acknowledged
#: yet, and the recorder's keep-all reader stops acknowledging when its own queue is
#: full, so this depth is what keeps "no message lost" true: 10 s of backlog at 1 kHz
#: (measured: three graphs at once on two cores, each recorder complete).
STEP_QOS = _reliable_qos(10000)

#: "Latched" topics (e.g. ``/ehra/run_info``): a late-joining subscriber that
#: also asks for transient_local gets the last message.
LATCHED_QOS = _reliable_qos(1, DurabilityPolicy.TRANSIENT_LOCAL)

#: Reader side of a latched topic with several publishers (every node announces on
#: ``/ehra/run_info``): depth 1 would keep only the last of the samples that arrive
#: together and drop the others.
LATCHED_READER_QOS = _reliable_qos(100, DurabilityPolicy.TRANSIENT_LOCAL)

#: Events (``/diagnostics``): reliable, a few messages deep (rare, must reach the recorder).
EVENTS_QOS = _reliable_qos(50)

#: The contract's QoS names (ehra_ros.ros.contract.QOS_*) -> (publisher, subscriber) profiles.
QOS_BY_NAME = {'step': (STEP_QOS, STEP_QOS), 'latched': (LATCHED_QOS, LATCHED_READER_QOS),
               'events': (EVENTS_QOS, EVENTS_QOS)}
