"""fault_injector node: sits in the sensor path and drives the actuator-side faults.

raw readings -> (+ position-sensor fault eq 7, the sensor-fault classes, noise, NaN read-outs,
dropouts) -> measured readings of the same types and stamp (a transparent proxy: the three
reading messages of a sample are paired by stamp, see ehra_ros.ros.messages), and per sample
the leakage coefficient (eq 46) and
disturbance gains (eq 45) that the plant holds over the next period.  Every fault section
of ehra_ros.model.scenario.FAULT_SECTIONS has the parameters '<section>.enabled' and
'<section>.<field>', their defaults from the scenario file; changing them at run time (ros2
param set) switches or retunes that fault from the next sample on.  A dropout sample is
published as the 'no new sample' marker (all channels NaN, see ehra_ros.model.faults), so
lockstep advances through it.  The measured JointState's effort is A (P1 - P2) of the
measured pressures (A = displacement_m3_rad, as in config/plant.yaml), and each
FluidPressure's variance is that of the run's pressure noise (0 without sensor_noise).
"""
from __future__ import annotations

import sys

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from ..ros import contract, messages
from ..model.faults import FaultInjector
from ..model.parameters import ConfigError, PlantParameters
from ..model.scenario import FAULT_SECTIONS, check_fault_spec, faults_after_the_run
from ..ros.announcement import Announcer
from ..ros.graph_io import GraphIo
from ..ros.life_cycle import run_node
from ..ros.parameters import (ParameterSpec, dataclass_from_parameters, dataclass_specs, declare_parameters,
                              declare_rig_parameters)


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
        # A of the plant, for the effort (hydraulic torque) of the measured joint state.
        self.displacement_m3_rad = declare_parameters(self, dataclass_specs(
            PlantParameters, only=('displacement_m3_rad',)))['displacement_m3_rad']
        self.injector = FaultInjector(scenario)
        self.variances_Pa2 = (0.0, 0.0)
        self.apply(self.values)
        self.add_on_set_parameters_callback(self.on_set_parameters)

        self.io = GraphIo(self, self.rig, 'fault_injector')
        self.measured_pubs = [self.io.publishers[name] for name in contract.MEASURED_SENSOR_TOPICS]
        self.actuator_pub = self.io.publishers[contract.ACTUATOR_FAULTS]
        self.truth_pub = self.io.publishers[contract.TRUTH_FAULTS]
        self.actuator_encode = messages.LayoutCodec(contract.ACTUATOR_FAULTS).encode
        self.truth_encode = messages.LayoutCodec(contract.TRUTH_FAULTS).encode
        self.io.subscribe_readings(contract.RAW_SENSOR_TOPICS, self.step)
        self.announcer = Announcer(self, self.rig, self.io.requirements(), {
            'scenario_file': self.rig.scenario_path, 'scenario': scenario.to_dict(), 'parameters': self.values})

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
        noise = specs['sensor_noise']
        self.variances_Pa2 = (0.0, 0.0) if noise is None else (
            (noise.chamber_1_pressure_std_MPa * 1e6) ** 2, (noise.chamber_2_pressure_std_MPa * 1e6) ** 2)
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

    def step(self, time_s: float, parts: dict) -> None:
        sample = messages.sample_of(time_s, parts)
        measured, actuator, truth = self.injector.step(sample)
        for publisher, raw in zip(self.measured_pubs,
                                  messages.encode_readings(measured, self.displacement_m3_rad, self.variances_Pa2)):
            publisher.publish(raw)
        self.actuator_pub.publish(self.actuator_encode([measured.time_s, *actuator]))
        self.truth_pub.publish(self.truth_encode(list(truth)))


def main(args=None):
    sys.exit(run_node(FaultInjectorNode, args))


if __name__ == '__main__':
    main()
