"""controller node: ABTSMC (default), TSMC, PIDC, PID or flow_ftc from ehra_ros.core.controllers.

Pairs each measured sample with the FDI's flag and estimated angle for that sample (FIFO
queues: exactly one of each per step, reliable QoS), forms x_bar_1 of eq 23 and
publishes the valve command [V] and its internal estimates.

Bad data: a NaN/inf input the controller reads (sensor read-out, FDI estimate; flow_ftc reads no
angle channel) never reaches the valve: the
SafeController holds the last good command for ``invalid_input_hold_s``, then 0 V.  The
controller flags it in its state (input_valid = 0) and, on each change, with a
DiagnosticStatus 'ehra/controller/input' on /diagnostics (WARN when invalid, OK when valid).
"""
from __future__ import annotations

import collections
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from std_msgs.msg import Bool, Float64

from .. import topics
from ..core.controllers import CONTROLLER_TYPES, BacksteppingParameters, ControllerConfig, FlowFtcParameters, \
    PidParameters, make_controller
from ..core.observer import FdiOutput
from ..core.parameters import PlantParameters
from ..core.plant import SensorSample
from ..ros_common import STEP_QOS, ParameterSpec, declare_parameters, run_node
from .graph_support import Announcer, LayoutPublisher, dataclass_specs, declare_dataclass, declare_rig_parameters, \
    subscribe_layout, subscriber_need


class Controller(Node):
    def __init__(self):
        super().__init__('controller')
        self.rig = declare_rig_parameters(self)
        values = declare_parameters(self, [
            ParameterSpec('controller_type', ControllerConfig.controller_type, f'one of {", ".join(CONTROLLER_TYPES)}'),
            *dataclass_specs(ControllerConfig, only=('invalid_input_hold_s', 'computation_delay_steps'))])
        config = ControllerConfig(
            controller_type=values['controller_type'], invalid_input_hold_s=values['invalid_input_hold_s'],
            computation_delay_steps=values['computation_delay_steps'],
            backstepping=declare_dataclass(self, BacksteppingParameters, 'backstepping.'),
            pid=declare_dataclass(self, PidParameters, 'pid.'),
            flow_ftc=declare_dataclass(self, FlowFtcParameters, 'flow_ftc.'),
            model=declare_dataclass(self, PlantParameters, 'model.'))
        self.controller = make_controller(config, self.rig.control_period_s)
        self.reference = self.rig.scenario.reference
        self.measured = collections.deque()
        self.flags = collections.deque()
        self.angles = collections.deque()
        self.command_pub = self.create_publisher(Float64, topics.VALVE_COMMAND, STEP_QOS)
        self.state_pub = LayoutPublisher(self, topics.CONTROLLER_STATE, STEP_QOS)
        subscribe_layout(self, topics.MEASURED_SENSORS, self.on_measured, STEP_QOS)
        self.create_subscription(Bool, topics.FAULT_FLAG, self.on_flag, STEP_QOS)
        self.create_subscription(Float64, topics.ESTIMATED_ANGLE, self.on_angle, STEP_QOS)
        self.command = Float64()
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 50)
        self.input_valid = True
        recording = self.rig.recording
        self.announcer = Announcer(self, self.rig, [
            (self.command_pub, subscriber_need(1, recording)),
            (self.state_pub.publisher, subscriber_need(0, recording)),
            (self.diagnostics_pub, subscriber_need(0, recording)),
        ], {'controller': config})

    def on_measured(self, values) -> None:
        self.measured.append(SensorSample(*values))
        self.try_compute()

    def on_flag(self, msg: Bool) -> None:
        self.flags.append(msg.data)
        self.try_compute()

    def on_angle(self, msg: Float64) -> None:
        self.angles.append(msg.data)
        self.try_compute()

    def try_compute(self) -> None:
        while self.measured and self.flags and self.angles:
            sample, detected, estimate = self.measured.popleft(), self.flags.popleft(), self.angles.popleft()
            fdi = FdiOutput(sample.time_s, estimate, float('nan'), detected,
                            estimate if detected else sample.angle_rad, True)
            reference = self.reference(sample.time_s)
            u = self.controller.compute(sample, fdi, reference)
            self.command.data = u
            self.command_pub.publish(self.command)
            self.state_pub.publish([sample.time_s, fdi.selected_angle_rad, reference[0],
                                    *self.controller.estimates(), float(detected),
                                    float(self.controller.input_valid)])
            if self.controller.input_valid != self.input_valid:
                self.report_input(sample, estimate, u)

    def report_input(self, sample: SensorSample, estimate: float, command_V: float) -> None:
        self.input_valid = valid = self.controller.input_valid
        if valid:
            message = f'inputs valid again at t = {sample.time_s:.6g} s'
            self.get_logger().info(message)
        else:
            message = (f'non-finite input at t = {sample.time_s:.6g} s (sensors {tuple(sample)}, '
                       f'estimated angle {estimate}): holding {command_V:.6g} V, then 0 V')
            self.get_logger().warning(message)
        status = DiagnosticStatus(level=DiagnosticStatus.OK if valid else DiagnosticStatus.WARN,
                                  name='ehra/controller/input', message=message, hardware_id='ehra_controller',
                                  values=[KeyValue(key='sample_time_s', value=repr(sample.time_s)),
                                          KeyValue(key='command_V', value=repr(command_V))])
        self.diagnostics_pub.publish(DiagnosticArray(status=[status]))


def main(args=None):
    sys.exit(run_node(Controller, args))


if __name__ == '__main__':
    main()
