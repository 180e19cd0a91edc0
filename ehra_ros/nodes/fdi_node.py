"""fdi node: the nonlinear unknown input observer (eqs 13-14) with fault detection (eq 23).

Per measured sample it publishes the estimated angle x_hat_1 [rad], the fault flag
|f_s_hat| >= chi and the sensor-fault estimate f_s_hat [rad] (in that order).  The LMI design
is read from the cache (solved with cvxpy on the first run only).
"""
from __future__ import annotations

import sys

from rclpy.node import Node
from std_msgs.msg import Bool, Float64

from .. import topics
from ..core.nuio_design import NuioDesignParameters, cached_design
from ..core.observer import FdiParameters, Nuio
from ..core.parameters import PlantParameters
from ..core.plant import SensorSample
from ..ros_common import STEP_QOS, run_node
from .graph_support import Announcer, declare_dataclass, declare_rig_parameters, subscribe_layout, subscriber_need


class Fdi(Node):
    def __init__(self):
        super().__init__('fdi')
        self.rig = declare_rig_parameters(self)
        fdi_params = declare_dataclass(self, FdiParameters)
        design_params = declare_dataclass(self, NuioDesignParameters)
        model = declare_dataclass(self, PlantParameters, 'model.')
        design = cached_design(design_params)
        self.nuio = Nuio(design, fdi_params, model, self.rig.control_period_s)
        self.estimate_pub = self.create_publisher(Float64, topics.FAULT_ESTIMATE, STEP_QOS)
        self.angle_pub = self.create_publisher(Float64, topics.ESTIMATED_ANGLE, STEP_QOS)
        self.flag_pub = self.create_publisher(Bool, topics.FAULT_FLAG, STEP_QOS)
        subscribe_layout(self, topics.MEASURED_SENSORS, self.on_measured, STEP_QOS)
        self.detected = False
        self.angle, self.flag, self.estimate = Float64(), Bool(), Float64()
        recording = self.rig.recording
        self.announcer = Announcer(self, self.rig, [
            (self.estimate_pub, subscriber_need(0, recording)),
            (self.angle_pub, subscriber_need(1, recording)),
            (self.flag_pub, subscriber_need(1, recording)),
        ], {'fdi': fdi_params, 'nuio_design': design_params, 'model': model, 'design_report': design.report,
            'L': design.L.tolist(), 'N': design.N.tolist(), 'M': design.M.tolist()})

    def on_measured(self, values) -> None:
        out = self.nuio.update(SensorSample(*values))
        # The controller waits for the angle and the flag: publish those first.
        self.angle.data = out.estimated_angle_rad
        self.angle_pub.publish(self.angle)
        self.flag.data = out.fault_detected
        self.flag_pub.publish(self.flag)
        self.estimate.data = out.fault_estimate_rad
        self.estimate_pub.publish(self.estimate)
        if out.fault_detected != self.detected:
            self.detected = out.fault_detected
            self.get_logger().info(f'sensor fault {"detected" if out.fault_detected else "cleared"} at '
                                   f't = {out.time_s:.4f} s, f_s_hat = {out.fault_estimate_rad:.5f} rad')


def main(args=None):
    sys.exit(run_node(Fdi, args))


if __name__ == '__main__':
    main()
