"""Joining the ehra_ros rig by its documented contract (the rig's README, "Bring your own
node"), with rclpy and the standard message packages only.

What every node of the rig does, and this module does for a user's node:

* QoS: the per-step topics are reliable, volatile, keep-last 10000; ``/ehra/run_info`` is
  reliable, transient_local (latched), depth 1 for the announcer, 100 for a reader.
* The plant announces itself first on ``/ehra/run_info``: its JSON has ``"node": "plant"``
  and ``"rig"`` with ``control_period_s``, ``duration_s`` and ``recording`` (whether a
  recorder takes the run).
* A node announces itself once each of its publishers has the subscribers the contract
  lists (its consumers, plus the recorder when ``rig.recording``): the JSON object
  ``{"node": <role>, "name": <label>, "contract_version": 2, ...}``.  In lockstep the plant
  publishes sample 0 only when every node announced, so no sample is lost.
* The node subscribes to ``/clock`` (the plant waits for every node's /clock subscription).
* The run ends when ``/clock`` reaches ``rig.duration_s`` (the plant has applied the last
  command and exits); a node then waits until its samples are acknowledged (the recorder's
  copy) and exits 0.  If the plant's ``/clock`` publisher leaves before that, the run was cut
  short (watchdog, start-up failure, Ctrl-C): exit 1.
"""
from __future__ import annotations

import json
import math
import signal

import rclpy
from rclpy.clock import Clock as WallClock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

CONTRACT_VERSION = 2
RUN_INFO = '/ehra/run_info'
FRAME_ID = 'ehra_actuator'
STEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
ANNOUNCE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
RUN_INFO_READER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)


def stamp_ns(stamp) -> int:
    """A builtin_interfaces/Time as integer nanoseconds (the key messages are paired by)."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def finite(*values) -> bool:
    return all(math.isfinite(v) for v in values)


class StampPairing:
    """Collects the parts of one sample by header.stamp; hands them back once all are in.
    Older incomplete samples are dropped when a newer one completes (never in lockstep)."""

    def __init__(self, parts):
        self.parts = frozenset(parts)
        self.pending: dict[int, dict] = {}

    def add(self, part: str, stamp: int, value):
        entry = self.pending.setdefault(stamp, {})
        entry[part] = value
        if entry.keys() != self.parts:
            return None
        for older in [s for s in self.pending if s <= stamp]:
            del self.pending[older]
        return entry


class RigJoin:
    """The join protocol for ``node`` in ``role`` ('controller' or 'fdi'), announced as ``name``.

    ``outputs``: (publisher, subscribers the contract lists for its topic, without the
    recorder).  ``rig`` is the plant's rig dict once it announced (None before)."""

    def __init__(self, node, role: str, name: str, outputs, details: dict | None = None):
        self.node, self.role, self.name = node, role, name
        self.outputs = list(outputs)
        self.details = details or {}
        self.rig = None
        self.clock_ns = -1
        self.announced = False
        self.plant_seen = False
        self.exit_code = None
        self.announcer = node.create_publisher(String, RUN_INFO, ANNOUNCE_QOS)
        node.create_subscription(String, RUN_INFO, self.on_run_info, RUN_INFO_READER_QOS)
        node.create_subscription(Clock, '/clock', self.on_clock, STEP_QOS)
        # Wall-clock timer: a node timer would follow /clock with use_sim_time.
        node.create_timer(0.05, self.tick, clock=WallClock(clock_type=ClockType.STEADY_TIME))

    @property
    def control_period_s(self) -> float:
        return float(self.rig['control_period_s'])

    def on_run_info(self, msg: String) -> None:
        try:
            info = json.loads(msg.data)
        except ValueError:
            return
        if isinstance(info, dict) and info.get('node') == 'plant' and self.rig is None:
            self.rig = info['rig']
            self.node.get_logger().info(f"rig: T = {self.rig['control_period_s']} s, "
                                        f"{self.rig['duration_s']} s, recording {self.rig['recording']}")

    def on_clock(self, msg: Clock) -> None:
        self.clock_ns = max(self.clock_ns, stamp_ns(msg.clock))

    def tick(self) -> None:
        if self.rig is None or self.exit_code is not None:
            return
        recorder = 1 if self.rig['recording'] else 0
        if not self.announced and all(pub.get_subscription_count() >= need + recorder for pub, need in self.outputs):
            self.announced = True
            self.announcer.publish(String(data=json.dumps({
                'node': self.role, 'name': self.name, 'contract_version': CONTRACT_VERSION,
                'rig': {'control_period_s': self.control_period_s}, **self.details})))
            self.node.get_logger().info(f"announced as {self.role} '{self.name}'")
        period = self.control_period_s
        end_ns = round(round(float(self.rig['duration_s']) / period) * period * 1e9 - period * 0.5e9)
        if self.clock_ns >= end_ns:
            self.node.get_logger().info(f'run complete at t = {self.clock_ns * 1e-9:.6g} s')
            self.exit_code = 0
        elif self.node.count_publishers('/clock') > 0:
            self.plant_seen = True
        elif self.plant_seen:
            self.node.get_logger().error(f'the plant left at t = {self.clock_ns * 1e-9:.6g} s before the end '
                                         'of the run: run incomplete')
            self.exit_code = 1


def run(node_class) -> int:
    """Spin a node with a ``join`` (RigJoin) until its run ends; wait until its samples are
    acknowledged, then return its exit code (130 on SIGINT/SIGTERM).  rclpy's events
    executor where it exists (fast), with our own signal handlers (rclpy 7.1's would leave
    it spinning after Ctrl-C)."""
    try:
        from rclpy.experimental.events_executor import EventsExecutor as Executor
    except ImportError:
        Executor = SingleThreadedExecutor
    stopped = []
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: stopped.append(signum))
    node = node_class()
    executor = Executor()
    executor.add_node(node)
    try:
        while node.join.exit_code is None and not stopped:
            executor.spin_once(timeout_sec=0.1)
        for publisher, _ in node.join.outputs:
            publisher.wait_for_all_acked(Duration(seconds=5.0))
    except ExternalShutdownException:
        stopped.append(signal.SIGINT)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 128 + stopped[0] if stopped else node.join.exit_code
