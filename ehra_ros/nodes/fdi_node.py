"""fdi node: the nonlinear unknown input observer (eqs 13-14) with fault detection (eq 23).

Per measured sample (its three reading messages paired by stamp) it publishes the estimated
angle x_hat_1 [rad] (sensor_msgs/JointState stamped with the sample time), then the fault
flag |f_s_hat| >= chi (std_msgs/Bool) and the sensor-fault estimate f_s_hat [rad]
(std_msgs/Float64), in that order: the headerless two belong to the estimated angle
published just before them (ehra_ros.ros.contract).  The LMI design is read from the cache
(solved with cvxpy on the first run only).
"""
from __future__ import annotations

import sys

from rclpy.node import Node
from ..ros import cdr, contract, messages
from ..model.nuio_design import NuioDesignParameters, cached_design
from ..model.observer import FdiParameters, Nuio
from ..model.parameters import PlantParameters
from ..ros.life_cycle import run_node
from ..ros.announcement import Announcer
from ..ros.graph_io import GraphIo
from ..model import plugins
from ..ros.node_reports import report_every_sample_dropped
from ..ros.parameters import (ParameterSpec, declare_dataclass, declare_parameters, declare_plugin_section,
                              declare_rig_parameters)


class Fdi(Node):
    def __init__(self):
        super().__init__('fdi')
        self.rig = declare_rig_parameters(self)
        self.fdi_type = fdi_type = declare_parameters(self, [ParameterSpec(
            'fdi_type', plugins.NUIO, 'nuio, or a plugin (package.module:Class or an entry point)')])['fdi_type']
        fdi_params = declare_dataclass(self, FdiParameters)
        model = declare_dataclass(self, PlantParameters, 'model.')
        if fdi_type == plugins.NUIO:
            design_params = declare_dataclass(self, NuioDesignParameters)
            design = cached_design(design_params)
            self.fdi = Nuio(design, fdi_params, model, self.rig.control_period_s)
            run_info = {'fdi': fdi_params, 'nuio_design': design_params, 'model': model,
                        'design_report': design.report, 'L': design.L.tolist(), 'N': design.N.tolist(),
                        'M': design.M.tolist()}
        else:   # a plugin (model.plugins), in the SafeFdi the in-process runner uses too
            section = declare_plugin_section(self, plugins.load_class(fdi_type, plugins.FDI, (plugins.NUIO,)).Parameters)
            self.fdi = plugins.SafeFdi(plugins.build(fdi_type, plugins.FDI, dict(section), model,
                                                      self.rig.control_period_s, 'fdi.yaml', (plugins.NUIO,)), fdi_type)
            # Under 'fdi' like ours: the node is ours (not an external one), running the plugin.
            run_info = {'fdi': {'fdi_type': fdi_type, 'plugin': dict(section)}, 'model': model}
        self.io = GraphIo(self, self.rig, 'fdi')
        self.angle_pub = self.io.publishers[contract.ESTIMATED_ANGLE]
        self.flag_pub = self.io.publishers[contract.FAULT_FLAG]
        self.estimate_pub = self.io.publishers[contract.FAULT_ESTIMATE]
        self.io.subscribe_readings(contract.MEASURED_SENSOR_TOPICS, self.step)
        self.detected = False
        self.steps_computed = 0
        self.announcer = Announcer(self, self.rig, self.io.requirements(), run_info,
                                   name=contract.BUILT_IN_FDI_NAME if fdi_type == plugins.NUIO else fdi_type)

    def finalize(self) -> None:
        """The flag policy's result in one line (the bag has every flag; this is for the log)."""
        policy = self.fdi.params.flag_policy if isinstance(self.fdi, Nuio) else self.fdi_type
        self.get_logger().info(f'fault flag ({policy}): {self.fdi.flag_rises} rise(s)')
        if isinstance(self.fdi, plugins.SafeFdi) and self.fdi.faults:
            self.get_logger().warning(f'{self.fdi.faults} sample(s) where the FDI failed (first at '
                                      f'{self.fdi.first_fault}): published as invalid samples')
        report_every_sample_dropped(self)

    def step(self, time_s: float, parts: dict) -> None:
        self.steps_computed += 1
        sample = messages.sample_of(time_s, parts)
        out = self.fdi.update(sample)
        # The controller waits for the angle and the flag: publish those first.
        self.angle_pub.publish(messages.encode_joint_position(out.time_s, out.estimated_angle_rad))
        self.flag_pub.publish(cdr.encode_bool(out.fault_detected))
        self.estimate_pub.publish(cdr.encode_float64(out.fault_estimate_rad))
        if out.fault_detected != self.detected:
            self.detected = out.fault_detected
            self.get_logger().info(f'sensor fault {"detected" if out.fault_detected else "cleared"} at '
                                   f't = {out.time_s:.4f} s, f_s_hat = {out.fault_estimate_rad:.5f} rad')


def main(args=None):
    sys.exit(run_node(Fdi, args))


if __name__ == '__main__':
    main()
