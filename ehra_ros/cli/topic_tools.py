"""`ehra topic list|echo|hz`: live topic inspection with rclpy alone (no ros2cli needed).

On a full ROS 2 install ``ros2 topic list/echo/hz`` work on our topics just as well; these
exist for the pip-wheel venv, which ships rclpy without ros2cli.

* list: topic names (with ``-t`` their types, ``-v`` publisher/subscriber counts) from the
  graph after a short discovery wait.
* echo: subscribes with the message type advertised on the topic, a QoS compatible with
  every publisher (transient_local when they all are, so latched run info is received),
  prints each message as YAML-style text separated by ``---``.
* hz: subscribes raw (no deserialisation, cheap at 1 kHz), prints the average rate over
  the last ``window`` messages once a second, by receipt time on the wall clock or, with
  ``--clock sim``, on the latest /clock received before each message (sim time).  Receipt
  times are the middleware's reception stamps (message info), not the time the Python
  callback ran: a busy machine delays callbacks and delivers them in bursts, which would
  distort the rate by as much as the delay (seen: 126 Hz read for a 100 Hz topic).
"""
from __future__ import annotations

import math
import sys
import time
from collections import deque
from typing import Callable, TextIO

from ..ros import cdr
from ..ros.messages import import_message_class


class TopicToolError(RuntimeError):
    """The topic does not exist, has no usable type, or nothing arrived in time."""


def message_to_dict(message):
    """A ROS message as plain Python (dicts, lists, numbers, strings) via its field types."""
    if hasattr(message, 'get_fields_and_field_types'):
        return {name: message_to_dict(getattr(message, name)) for name in message.get_fields_and_field_types()}
    if isinstance(message, (bytes, bytearray)):
        return list(message)
    if isinstance(message, (list, tuple)) or type(message).__name__ in ('array', 'ndarray'):
        return [message_to_dict(v) for v in message]
    if hasattr(message, 'item'):  # numpy scalar
        return message.item()
    return message


def to_yaml_text(value, indent: int = 0) -> str:
    """YAML-style text of ``message_to_dict`` output (as ``ros2 topic echo`` prints it)."""
    pad = '  ' * indent
    if isinstance(value, dict):
        if not value:
            return pad + '{}'
        lines = []
        for key, item in value.items():
            if isinstance(item, dict) and item:
                lines.append(f'{pad}{key}:')
                lines.append(to_yaml_text(item, indent + 1))
            elif isinstance(item, list) and item and any(isinstance(v, dict) for v in item):
                lines.append(f'{pad}{key}:')
                for element in item:
                    text = to_yaml_text(element, indent + 1)  # '- ' takes the place of one level
                    lines.append(f'{pad}- {text[len(pad) + 2:]}')
            elif isinstance(item, list):
                lines.append(f'{pad}{key}:' + ('' if item else ' []'))
                lines.extend(f'{pad}- {_scalar(v)}' for v in item)
            else:
                lines.append(f'{pad}{key}: {_scalar(item)}')
        return '\n'.join(lines)
    return pad + _scalar(value)


def _scalar(value) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ('.nan' if math.isnan(value) else
                                                         ('.inf' if value > 0 else '-.inf'))
    if isinstance(value, str):
        return "''" if not value else ("'" + value.replace("'", "''") + "'" if any(
            c in value for c in ':#{}[],&*!|>%@`"\'\n') or value.strip() != value else value)
    return str(value)


class RateWindow:
    """Average rate [Hz] of the last ``size`` receipt times [s] (pure bookkeeping)."""

    def __init__(self, size: int):
        self.times = deque(maxlen=size + 1)

    def add(self, time_s: float) -> None:
        self.times.append(time_s)

    def statistics(self) -> dict | None:
        """rate [Hz], mean/min/max/std of the periods [s], window [messages]; None below 2 messages."""
        if len(self.times) < 2:
            return None
        stamps = list(self.times)
        periods = [b - a for a, b in zip(stamps, stamps[1:])]
        mean = (stamps[-1] - stamps[0]) / len(periods)
        std = math.sqrt(sum((p - mean) ** 2 for p in periods) / len(periods))
        return {'rate_hz': (1.0 / mean) if mean > 0 else math.inf, 'mean_period_s': mean,
                'min_period_s': min(periods), 'max_period_s': max(periods), 'std_period_s': std,
                'window': len(periods)}


def reception_stamp_ns(info: dict | None) -> int:
    """The middleware's reception stamp [ns, system clock] from a subscription's message
    info; now if the rmw provides none (0)."""
    stamp = info.get('received_timestamp') if info else 0
    return stamp if stamp else time.time_ns()


class SimTimeOfReceipt:
    """Sim time [s] of each message: the latest /clock received at or before its reception.

    Both go by middleware reception stamps [ns], so callbacks run late or out of order
    between the two subscriptions do not matter.  A message is resolved once a /clock
    received after it has been seen (until then a /clock received earlier may still be
    waiting in its queue).  Pure bookkeeping.
    """

    #: Bound on kept stamps (~100 s at 1 kHz): a topic that goes on while /clock stops (or the
    #: reverse) cannot grow them without limit; the oldest go first.
    MAX_KEPT = 100_000

    def __init__(self):
        self.clock_receipts_ns: deque[int] = deque(maxlen=self.MAX_KEPT)
        self.clock_times_s: deque[float] = deque(maxlen=self.MAX_KEPT)     # appended in pairs with the above
        self.pending_receipts_ns: deque[int] = deque(maxlen=self.MAX_KEPT)

    def add_clock(self, received_ns: int, clock_s: float) -> None:
        if self.clock_receipts_ns and received_ns < self.clock_receipts_ns[-1]:
            received_ns = self.clock_receipts_ns[-1]       # keep the stamps sorted (equal stamps: later wins)
        self.clock_receipts_ns.append(received_ns)
        self.clock_times_s.append(clock_s)

    def add_message(self, received_ns: int) -> None:
        self.pending_receipts_ns.append(received_ns)

    def resolve(self) -> list[float]:
        """Sim times [s] of the messages resolvable now, in reception order."""
        resolved = []
        if not self.clock_receipts_ns:
            return resolved
        newest_clock_ns = self.clock_receipts_ns[-1]
        while self.pending_receipts_ns and self.pending_receipts_ns[0] <= newest_clock_ns:
            received_ns = self.pending_receipts_ns.popleft()
            # drop clocks superseded before this message (messages come in reception order)
            while len(self.clock_receipts_ns) > 1 and self.clock_receipts_ns[1] <= received_ns:
                self.clock_receipts_ns.popleft()
                self.clock_times_s.popleft()
            if self.clock_receipts_ns[0] <= received_ns:
                resolved.append(self.clock_times_s[0])
            # else: received before any /clock we saw: no sim time for it
        return resolved


# --- rclpy side ------------------------------------------------------------------------------

class _Session:
    """rclpy context + one node for a CLI command (DDS env from the caller)."""

    def __init__(self, name: str, use_sim_time: bool = False):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter

        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f'{name}_{_unique_suffix()}', context=self.context,
                                      parameter_overrides=[Parameter('use_sim_time', value=use_sim_time)],
                                      start_parameter_services=False)
        # Not the EventsExecutor: hz callbacks take message info, on which it fails in rclpy 7.1.6.
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_for(self, seconds: float, until: Callable[[], bool] = lambda: False) -> None:
        deadline = time.monotonic() + seconds
        while not until() and self.context.ok():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            self.executor.spin_once(timeout_sec=min(remaining, 0.05))

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _unique_suffix() -> str:
    import os

    return f'{os.getpid()}'


def topic_list(discovery_wait_s: float = 1.0, show_types: bool = False, verbose: bool = False,
               out: TextIO = sys.stdout) -> list[tuple[str, list[str]]]:
    """Print (and return) the topics in the graph after ``discovery_wait_s`` of discovery."""
    with _Session('ehra_topic_list') as session:
        session.spin_for(discovery_wait_s)
        own = session.node
        found = sorted(own.get_topic_names_and_types())
        for name, types in found:
            line = name
            if show_types or verbose:
                line += f' [{", ".join(types)}]'
            if verbose:
                line += f'  {own.count_publishers(name)} publisher(s), {own.count_subscribers(name)} subscriber(s)'
            print(line, file=out, flush=True)
        return found


def _wait_for_publishers(session: _Session, topic: str, timeout_s: float):
    """(message class name, [publisher QoS]) of ``topic`` once it has a publisher."""
    infos = []

    def has_publisher() -> bool:
        infos[:] = session.node.get_publishers_info_by_topic(topic)
        return bool(infos)

    session.spin_for(timeout_s, has_publisher)
    if not infos:
        raise TopicToolError(f'no publisher on {topic} within {timeout_s:g} s')
    types = sorted({info.topic_type for info in infos})
    if len(types) > 1:
        raise TopicToolError(f'{topic} is advertised with several types: {", ".join(types)}')
    return types[0], [info.qos_profile for info in infos]


def compatible_qos(publisher_profiles, depth: int = 100):
    """Reliable unless a publisher is best effort; transient_local if every publisher is."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = all(p.reliability != ReliabilityPolicy.BEST_EFFORT for p in publisher_profiles)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publisher_profiles)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def topic_echo(topic: str, once: bool = False, count: int = 0, timeout_s: float = 10.0, duration_s: float = 0.0,
               out: TextIO = sys.stdout) -> int:
    """Print messages of ``topic``; returns how many were printed.

    Stops after the first (``once``), after ``count`` messages, after ``duration_s`` of wall
    time, or on Ctrl-C.  TopicToolError if no publisher or (with once/count) no message
    arrives within ``timeout_s``.
    """
    limit = 1 if once else count
    printed = [0]
    with _Session('ehra_topic_echo') as session:
        msgtype, profiles = _wait_for_publishers(session, topic, timeout_s)
        message_class = import_message_class(msgtype)

        def on_message(message) -> None:
            if limit and printed[0] >= limit:
                return
            print(to_yaml_text(message_to_dict(message)), file=out)
            print('---', file=out, flush=True)
            printed[0] += 1

        session.node.create_subscription(message_class, topic, on_message, compatible_qos(profiles))
        done = (lambda: printed[0] >= limit) if limit else (lambda: False)
        try:
            if limit:
                session.spin_for(timeout_s, done)
                if printed[0] < limit:
                    raise TopicToolError(f'{printed[0]} of {limit} message(s) on {topic} within {timeout_s:g} s')
            else:
                session.spin_for(duration_s if duration_s > 0 else math.inf)
        except KeyboardInterrupt:
            pass
    return printed[0]


def topic_hz(topic: str, window: int = 1000, clock: str = 'wall', duration_s: float = 0.0,
             timeout_s: float = 10.0, report_period_s: float = 1.0, out: TextIO = sys.stdout) -> dict | None:
    """Print the average rate of ``topic`` once per ``report_period_s`` of wall time.

    clock 'wall': middleware reception stamps (system clock); 'sim': the latest /clock
    received before each message (sim time; requires a /clock publisher).  Runs for
    ``duration_s`` of wall time (0 = until Ctrl-C) and returns the last statistics (None if
    < 2 messages arrived).
    """
    if clock not in ('wall', 'sim'):
        raise TopicToolError(f"clock must be 'wall' or 'sim', not {clock!r}")
    rates = RateWindow(window)
    received = [0]
    sim_times = SimTimeOfReceipt()
    start_ns = time.time_ns()      # wall stamps relative to it: float seconds keep ns resolution
    last = [None]
    with _Session('ehra_topic_hz') as session:
        msgtype, profiles = _wait_for_publishers(session, topic, timeout_s)
        if clock == 'sim':
            from rosgraph_msgs.msg import Clock as ClockMsg

            def on_clock(raw: bytes, info: dict) -> None:
                clock_s = cdr.leading_stamp_ns(raw) * 1e-9
                if topic == '/clock':
                    rates.add(clock_s)
                    received[0] += 1
                else:
                    sim_times.add_clock(reception_stamp_ns(info), clock_s)

            _, clock_profiles = _wait_for_publishers(session, '/clock', timeout_s)
            session.node.create_subscription(ClockMsg, '/clock', on_clock, compatible_qos(clock_profiles, 1000),
                                             raw=True)

        def on_message(_raw: bytes, info: dict) -> None:
            received[0] += 1
            if clock == 'wall':
                rates.add((reception_stamp_ns(info) - start_ns) * 1e-9)
            else:
                sim_times.add_message(reception_stamp_ns(info))

        if not (clock == 'sim' and topic == '/clock'):
            session.node.create_subscription(import_message_class(msgtype), topic, on_message,
                                             compatible_qos(profiles, 1000), raw=True)
        end = time.monotonic() + duration_s if duration_s > 0 else math.inf
        try:
            while time.monotonic() < end and session.context.ok():
                before = received[0]
                session.spin_for(min(report_period_s, end - time.monotonic()))
                for sim_time_s in sim_times.resolve():
                    rates.add(sim_time_s)
                stats = rates.statistics()
                if stats is None or received[0] == before:
                    print(f'{topic}: no new messages', file=out, flush=True)
                    continue
                last[0] = stats
                print(f'average rate: {stats["rate_hz"]:.3f} Hz ({clock} time)\n'
                      f'\tmin: {stats["min_period_s"]:.6f}s max: {stats["max_period_s"]:.6f}s '
                      f'std dev: {stats["std_period_s"]:.6f}s window: {stats["window"]}', file=out, flush=True)
        except KeyboardInterrupt:
            pass
    return last[0]
