"""controller node: ABTSMC (default), TSMC, PIDC, PID, flow_ftc or isolating_ftc from ehra_ros.model.controllers.

Pairs each measured sample (its three reading messages) with the reference of the same
stamp, the FDI's estimated angle of the same stamp and the fault flag published right after
that estimate (ehra_ros.ros.contract, ehra_ros.ros.messages), forms x_bar_1 of eq 23 and publishes
the valve command [V] stamped with the sample's time (sensor_msgs/JointState, effort) and
its internal estimates, and the sensor isolation of its own FDI (isolating_ftc; 0 and NaN for
the others) on /ehra/fdi/isolation.  q_d and dq_d come from the reference message; the higher
derivatives the backstepping needs from the same scenario's analytic reference.

Bad data: a NaN/inf input the controller reads (sensor read-out, FDI estimate; flow_ftc reads no
angle channel) never reaches the valve: the
SafeController holds the last good command for ``invalid_input_hold_s``, then 0 V.  The
controller flags it in its state (input_valid = 0) and, on each change, with a
DiagnosticStatus 'ehra/controller/input' on /diagnostics (WARN when invalid, OK when valid).
"""
from __future__ import annotations

import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from ..ros import cdr, contract, messages
from ..model.controllers import CONTROLLER_TYPES, BacksteppingParameters, ControllerConfig, FlowFtcParameters, \
    PidParameters, make_controller
from ..model.isolation import IsolationParameters
from ..model.observer import FdiOutput
from ..model.parameters import PlantParameters
from ..model.plant import SensorSample
from ..ros.announcement import Announcer
from ..ros.graph_io import GraphIo
from ..ros.life_cycle import run_node
from ..model import plugins
from ..ros.node_reports import report_every_sample_dropped
from ..ros.parameters import (ParameterSpec, dataclass_specs, declare_dataclass, declare_parameters,
                              declare_plugin_section, declare_rig_parameters)


class Controller(Node):
    def __init__(self):
        super().__init__('controller')
        self.rig = declare_rig_parameters(self)
        values = declare_parameters(self, [
            ParameterSpec('controller_type', ControllerConfig.controller_type,
                          f'one of {", ".join(CONTROLLER_TYPES)}, or a plugin (package.module:Class or an entry point)'),
            *dataclass_specs(ControllerConfig, only=('invalid_input_hold_s', 'computation_delay_steps'))])
        kind = values['controller_type']
        # A plugin's own section (model.plugins): declared from its Parameters dataclass, if it has one.
        plugin = () if kind in CONTROLLER_TYPES else declare_plugin_section(
            self, plugins.load_class(kind, plugins.CONTROLLER, CONTROLLER_TYPES).Parameters)
        config = ControllerConfig(
            controller_type=kind, plugin=plugin, invalid_input_hold_s=values['invalid_input_hold_s'],
            computation_delay_steps=values['computation_delay_steps'],
            backstepping=declare_dataclass(self, BacksteppingParameters, 'backstepping.'),
            pid=declare_dataclass(self, PidParameters, 'pid.'),
            flow_ftc=declare_dataclass(self, FlowFtcParameters, 'flow_ftc.'),
            isolation=declare_dataclass(self, IsolationParameters, 'isolation.'),
            model=declare_dataclass(self, PlantParameters, 'model.'))
        self.controller = make_controller(config, self.rig.control_period_s)
        self.reference = self.rig.scenario.reference
        self.io = GraphIo(self, self.rig, 'controller')
        self.command_pub = self.io.publishers[contract.VALVE_COMMAND]
        self.state_pub = self.io.publishers[contract.CONTROLLER_STATE]
        self.state_encode = messages.LayoutCodec(contract.CONTROLLER_STATE).encode
        self.isolation_pub = self.io.publishers[contract.SENSOR_ISOLATION]
        self.isolation_encode = messages.LayoutCodec(contract.SENSOR_ISOLATION).encode
        self.diagnostics_pub = self.io.publisher(contract.DIAGNOSTICS)
        # The flag (headerless) belongs to the estimated angle published just before it.
        self.fdi_pairing = messages.OrderedPairing()
        self.feed = self.io.subscribe_readings(contract.MEASURED_SENSOR_TOPICS, self.compute,
                                               extra_parts=('fdi', 'reference'))
        self.io.subscribe(contract.ESTIMATED_ANGLE, self.on_angle)
        self.io.subscribe(contract.FAULT_FLAG, self.on_flag)
        self.io.subscribe(contract.REFERENCE, self.on_reference)
        self.input_valid = True
        self.steps_computed = 0
        io_report = self.io.exit_report
        self.exit_report = lambda: io_report() + (
            [f'{self.controller.output_faults} non-finite command(s) computed and not sent (held / 0 V instead; the '
             'controller restarted from its initial state)'] if self.controller.output_faults else [])
        self.announcer = Announcer(self, self.rig, self.io.requirements(), {'controller': config},
                                   name=config.controller_type)

    def finalize(self) -> None:
        """A controller that dropped every input sample says so and exits non-zero."""
        report_every_sample_dropped(self)

    def on_reference(self, raw: bytes) -> None:
        stamp, reference, implausible = messages.decode_reference(raw)
        if implausible:
            self.io.count(self.io.implausible, contract.REFERENCE, f'implausible reference at {stamp} ns: read as NaN')
        self.feed('reference', stamp, reference, contract.REFERENCE)

    def on_angle(self, raw: bytes) -> None:
        stamp, angle, implausible = messages.decode_estimated_angle(raw)
        if implausible:
            self.io.count(self.io.implausible, contract.ESTIMATED_ANGLE, f'implausible estimate at {stamp} ns: read '
                                                                         'as NaN')
        self.feed_fdi(self.fdi_pairing.add_stamp(stamp, angle))

    def on_flag(self, raw: bytes) -> None:
        self.feed_fdi(self.fdi_pairing.add_value(cdr.decode_bool(raw)))

    def feed_fdi(self, pairs) -> None:
        for stamp, estimate, detected in pairs:
            self.feed('fdi', stamp, (estimate, detected), contract.ESTIMATED_ANGLE)

    def compute(self, time_s: float, parts: dict) -> None:
        self.steps_computed += 1
        sample = messages.sample_of(time_s, parts)
        estimate, detected = parts['fdi']
        fdi = FdiOutput(sample.time_s, estimate, float('nan'), detected,
                        estimate if detected else sample.angle_rad, True)
        reference = (*parts['reference'], *self.reference(sample.time_s)[2:])
        u = self.controller.compute(sample, fdi, reference)
        self.command_pub.publish(messages.encode_command(sample.time_s, u))
        self.state_pub.publish(self.state_encode([sample.time_s, fdi.selected_angle_rad, reference[0],
                                                  *self.controller.estimates(), float(detected),
                                                  float(self.controller.input_valid)]))
        self.isolation_pub.publish(self.isolation_encode([sample.time_s, *self.controller.isolation()]))
        if self.controller.input_valid != self.input_valid:
            self.report_input(sample, estimate, u)

    def report_input(self, sample: SensorSample, estimate: float, command_V: float) -> None:
        self.input_valid = valid = self.controller.input_valid
        if valid:
            message = f'inputs valid again at t = {sample.time_s:.6g} s'
            self.get_logger().info(message)
        else:
            message = (f'non-finite or implausible input at t = {sample.time_s:.6g} s (sensors {tuple(sample)}, '
                       f'estimated angle {estimate}): holding {command_V:.6g} V, then 0 V')
            self.get_logger().warning(message)
        status = DiagnosticStatus(level=DiagnosticStatus.OK if valid else DiagnosticStatus.WARN,
                                  name='ehra/controller/input', message=message, hardware_id='ehra_controller',
                                  values=[KeyValue(key='sample_time_s', value=repr(sample.time_s)),
                                          KeyValue(key='command_V', value=repr(command_V))])
        array = DiagnosticArray(status=[status])
        array.header.stamp.sec, array.header.stamp.nanosec = contract.seconds_to_stamp(sample.time_s)
        array.header.frame_id = contract.FRAME_ID
        self.diagnostics_pub.publish(array)


def main(args=None):
    sys.exit(run_node(Controller, args))


if __name__ == '__main__':
    main()
