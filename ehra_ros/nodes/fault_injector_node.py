"""fault_injector node: sits in the sensor path and drives the actuator-side faults.

raw sensors -> (+ position-sensor fault eq 7, the sensor-fault classes, noise, NaN read-outs,
dropouts) -> measured sensors, and per sample the leakage coefficient (eq 46) and
disturbance gains (eq 45) that the plant holds over the next period.  Every fault section
of ehra_ros.core.scenario.FAULT_SECTIONS has the parameters '<section>.enabled' and
'<section>.<field>', their defaults from the scenario file; changing them at run time (ros2
param set) switches or retunes that fault from the next sample on.  A dropout sample is
published as the 'no new sample' marker (all channels NaN, see ehra_ros.core.faults), so
lockstep advances through it.
"""
from __future__ import annotations

import sys

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from .. import topics
from ..core.faults import FaultInjector
from ..core.parameters import ConfigError
from ..core.plant import SensorSample
from ..core.scenario import FAULT_SECTIONS, check_fault_spec, faults_after_the_run
from ..ros_common import STEP_QOS, ParameterSpec, declare_parameters, run_node
from .graph_support import Announcer, LayoutPublisher, dataclass_from_parameters, dataclass_specs, \
    declare_rig_parameters, subscribe_layout, subscriber_need


class FaultInjectorNode(Node):
    def __init__(self):
        super().__init__('fault_injector')
        self.rig = declare_rig_parameters(self)
        scenario = self.rig.scenario
        specs = []
        for name, cls in FAULT_SECTIONS.items():
            present = getattr(scenario, name)
            specs.append(ParameterSpec(f'{name}.enabled', present is not None, f'inject the {name} fault'))
            specs.extend(dataclass_specs(cls, f'{name}.', present))
        self.values = declare_parameters(self, specs)
        self.injector = FaultInjector(scenario)
        self.apply(self.values)
        self.add_on_set_parameters_callback(self.on_set_parameters)

        self.measured_pub = LayoutPublisher(self, topics.MEASURED_SENSORS, STEP_QOS)
        self.actuator_pub = LayoutPublisher(self, topics.ACTUATOR_FAULTS, STEP_QOS)
        self.truth_pub = LayoutPublisher(self, topics.TRUTH_FAULTS, STEP_QOS)
        subscribe_layout(self, topics.RAW_SENSORS, self.on_raw, STEP_QOS)
        recording = self.rig.recording
        self.announcer = Announcer(self, self.rig, [
            (self.measured_pub.publisher, subscriber_need(2, recording)),
            (self.actuator_pub.publisher, subscriber_need(1, recording)),
            (self.truth_pub.publisher, subscriber_need(0, recording)),
        ], {'scenario_file': self.rig.scenario_path, 'scenario': scenario.to_dict(),
            'parameters': self.values})

    def specs_from(self, values: dict) -> dict:
        """The fault specs (None where disabled) that ``values`` describe; ConfigError if invalid."""
        specs = {name: dataclass_from_parameters(cls, values, f'{name}.', self.get_name())
                 if values[f'{name}.enabled'] else None for name, cls in FAULT_SECTIONS.items()}
        for name, spec in specs.items():
            check_fault_spec(name, spec, self.get_name())
        return specs

    def apply(self, values: dict) -> None:
        specs = self.specs_from(values)
        self.injector.configure(**specs)
        late = faults_after_the_run(specs, self.rig.scenario.duration_s)
        if late:
            self.get_logger().warning(f'never active: the run ends at t = {self.rig.scenario.duration_s:g} s, '
                                      f"before the onset of {', '.join(late)}")

    def on_set_parameters(self, parameters) -> SetParametersResult:
        values = dict(self.values)
        values.update({p.name: p.value for p in parameters})
        try:
            self.apply(values)
        except (ConfigError, ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.values = values
        self.get_logger().info('faults reconfigured: ' + ', '.join(f'{p.name}={p.value}' for p in parameters))
        return SetParametersResult(successful=True)

    def on_raw(self, values) -> None:
        measured, actuator, truth = self.injector.step(SensorSample(*values))
        self.measured_pub.publish(list(measured))
        self.actuator_pub.publish([measured.time_s, *actuator])
        self.truth_pub.publish(list(truth))


def main(args=None):
    sys.exit(run_node(FaultInjectorNode, args))


if __name__ == '__main__':
    main()
