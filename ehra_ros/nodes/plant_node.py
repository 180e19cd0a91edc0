"""plant node: the EHRA and servo-valve, owner of the simulation clock.

Publishes /clock, the raw sensor sample and the ground truth each control period;
subscribes to the valve command and the actuator-side faults.

lockstep (default): sample k is published, and the plant advances to k + 1 only when it
    holds the command and the actuator faults computed from sample k; the run equals the
    in-process runner bit for bit.
realtime: a wall-clock timer (period T / real_time_factor) advances the plant with the
    latest command received (zero-order hold), so transport latency acts as on a rig.
"""
from __future__ import annotations

import collections
import json
import sys
import time

from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64, Float64MultiArray, String

from .. import topics
from ..core.parameters import PlantParameters
from ..core.plant import ActuatorFaults, EhraPlant
from ..ros_common import LATCHED_READER_QOS, STEP_QOS, ParameterSpec, declare_parameters, request_shutdown, run_node
from .graph_support import SIMULATION_NODES, Announcer, LayoutPublisher, declare_dataclass, declare_rig_parameters, \
    steady_clock, subscriber_need

MODES = ('lockstep', 'realtime')


class Plant(Node):
    def __init__(self):
        super().__init__('plant')
        self.rig = declare_rig_parameters(self)
        settings = declare_parameters(self, [
            ParameterSpec('mode', 'lockstep', 'lockstep (deterministic) or realtime (wall clock, ZOH)'),
            ParameterSpec('real_time_factor', 1.0, 'realtime mode: sim seconds per wall second', 0.01, 100.0),
            ParameterSpec('startup_timeout_s', 30.0, 'wall time to wait for the other nodes [s]', 0.1, 3600.0),
        ])
        if settings['mode'] not in MODES:
            raise ValueError(f'parameter mode = {settings["mode"]!r}: allowed {", ".join(MODES)}')
        self.mode = settings['mode']
        params = declare_dataclass(self, PlantParameters)
        period = self.rig.control_period_s
        self.plant = EhraPlant(params, period)
        self.reference = self.rig.scenario.reference
        self.steps = round(self.rig.scenario.duration_s / period)
        self.exit_code = None

        self.clock_pub = self.create_publisher(Clock, topics.CLOCK, STEP_QOS)
        self.raw_pub = LayoutPublisher(self, topics.RAW_SENSORS, STEP_QOS)
        self.truth_pub = LayoutPublisher(self, topics.TRUTH_STATE, STEP_QOS)
        self.commands = collections.deque()
        self.actuator = collections.deque()
        self.latest_command_V = 0.0
        self.latest_faults = ActuatorFaults()
        self.create_subscription(Float64, topics.VALVE_COMMAND, self.on_command, STEP_QOS)
        self.create_subscription(Float64MultiArray, topics.ACTUATOR_FAULTS, self.on_actuator_faults, STEP_QOS)

        self.announced = set()
        self.create_subscription(String, topics.RUN_INFO, self.on_run_info, LATCHED_READER_QOS)
        recording = self.rig.recording
        # Every node runs with use_sim_time (the plant included), so /clock is matched when
        # all of them and the recorder subscribe to it.
        clock_users = len(SIMULATION_NODES) + 1 if self.get_parameter('use_sim_time').value else 0
        self.own_requirements = [
            (self.clock_pub, subscriber_need(clock_users, recording)),
            (self.raw_pub.publisher, subscriber_need(1, recording)),
            (self.truth_pub.publisher, subscriber_need(0, recording)),
        ]
        self.started = False
        self._start_wall_deadline = time.monotonic() + settings['startup_timeout_s']
        self.start_timer = self.create_timer(0.02, self.try_start, clock=steady_clock())
        self.real_time_factor = settings['real_time_factor']
        self.announcer = Announcer(self, self.rig, [], {'plant': params, 'mode': self.mode,
                                                        'real_time_factor': self.real_time_factor})
        self.get_logger().info(f'plant ready: {self.mode}, T = {period} s, {self.steps} steps, '
                               f'scenario {self.rig.scenario.name}')

    # --- start-up -------------------------------------------------------------------
    def on_run_info(self, msg: String) -> None:
        try:
            self.announced.add(json.loads(msg.data).get('node'))
        except (ValueError, AttributeError):
            self.get_logger().warning(f'ignoring malformed run info: {msg.data[:80]!r}')

    def try_start(self) -> None:
        if self.started:
            return
        missing = [n for n in SIMULATION_NODES if n not in self.announced]
        unmatched = [pub.topic_name for pub, need in self.own_requirements if pub.get_subscription_count() < need]
        if missing or unmatched:
            if time.monotonic() > self._start_wall_deadline:
                self.get_logger().error(f'start-up timed out: waiting for nodes {missing} '
                                        f'and subscribers on {unmatched}')
                self.finish(3)
            return
        self.started = True
        self.start_timer.cancel()
        self.stepping_since = time.perf_counter()
        self.get_logger().info('all nodes ready: stepping')
        if self.mode == 'lockstep':
            self.publish_sample()
        else:
            period = self.rig.control_period_s / self.real_time_factor
            self.publish_sample()
            self.step_timer = self.create_timer(period, self.realtime_step, clock=steady_clock())

    # --- stepping -------------------------------------------------------------------
    def publish_sample(self) -> None:
        sample = self.plant.sample()
        t = sample.time_s
        clock = Clock()
        clock.clock.sec = int(t)
        clock.clock.nanosec = int(round((t - int(t)) * 1e9))
        if clock.clock.nanosec >= 1_000_000_000:
            clock.clock.sec += 1
            clock.clock.nanosec -= 1_000_000_000
        self.clock_pub.publish(clock)
        if self.plant.step_index >= self.steps:
            return
        self.raw_pub.publish(list(sample))
        self.truth_pub.publish([*sample, self.reference(t)[0]])

    def on_command(self, msg: Float64) -> None:
        self.latest_command_V = msg.data
        if self.mode == 'lockstep':
            self.commands.append(msg.data)
            self.lockstep_advance()

    def on_actuator_faults(self, msg: Float64MultiArray) -> None:
        time_s, leakage, viscous, coulomb = msg.data
        faults = ActuatorFaults(leakage, viscous, coulomb)
        self.latest_faults = faults
        if self.mode == 'lockstep':
            expected = self.plant.time_s + len(self.actuator) * self.rig.control_period_s
            if abs(time_s - expected) > 1e-9:
                self.get_logger().error(f'actuator faults for t = {time_s} s arrived, expected t = {expected} s')
                self.finish(4)
                return
            self.actuator.append(faults)
            self.lockstep_advance()

    def lockstep_advance(self) -> None:
        while self.commands and self.actuator and self.exit_code is None:
            self.step(self.commands.popleft(), self.actuator.popleft())

    def realtime_step(self) -> None:
        self.step(self.latest_command_V, self.latest_faults)

    def step(self, command_V: float, faults: ActuatorFaults) -> None:
        self.plant.advance(command_V, faults)
        self.publish_sample()
        if self.plant.step_index >= self.steps:
            wall = time.perf_counter() - self.stepping_since
            self.get_logger().info(
                f'run complete: {self.steps} steps, t = {self.plant.time_s:.6g} s in {wall:.3f} s wall '
                f'({wall / self.steps * 1e6:.1f} us/step, real-time factor {self.plant.time_s / wall:.2f})')
            self.finish(0)

    def finish(self, code: int) -> None:
        self.exit_code = code
        request_shutdown(self, code)


def main(args=None):
    sys.exit(run_node(Plant, args))


if __name__ == '__main__':
    main()
