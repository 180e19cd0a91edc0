"""A user's FDI for the ehra_ros rig: a plain residual-threshold detector of the
position-sensor fault, written against the rig's topic contract only.

The tachometer is healthy when the position sensor fails, so the angle is dead-reckoned
from it (forward Euler, started at the first measured angle) and the residual
r = y - x_hat is the sensor-fault estimate; the flag is |r| >= threshold.

Per sample:
  in   /ehra/sensors/measured/{joint_state, chamber_1_pressure, chamber_2_pressure}  (paired by stamp)
  out  /ehra/fdi/estimated_angle  sensor_msgs/JointState (x_hat, the sample's stamp), then
       /ehra/fdi/fault_flag       std_msgs/Bool     |r| >= threshold
       /ehra/fdi/fault_estimate   std_msgs/Float64  r [rad]
  (in this order: the headerless two belong to the estimate published just before them)

Run:  ros2 run my_pid_controller residual_fdi   (after `scripts/run_rig.sh --external fdi`)
"""
from __future__ import annotations

import math
import sys

from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Bool, Float64

from .rig_join import FRAME_ID, STEP_QOS, RigJoin, StampPairing, finite, run, stamp_ns

MEASURED = '/ehra/sensors/measured/'


class ResidualFdi(Node):
    def __init__(self):
        super().__init__('my_residual_fdi')
        name = self.declare_parameter('name', 'residual_fdi').value
        self.threshold_rad = math.radians(self.declare_parameter('threshold_deg', 5.0).value)
        self.angle_pub = self.create_publisher(JointState, '/ehra/fdi/estimated_angle', STEP_QOS)
        self.flag_pub = self.create_publisher(Bool, '/ehra/fdi/fault_flag', STEP_QOS)
        self.estimate_pub = self.create_publisher(Float64, '/ehra/fdi/fault_estimate', STEP_QOS)
        self.pairing = StampPairing(('joint', 'p1', 'p2'))
        self.estimate = None        # x_hat [rad]
        self.velocity = math.nan    # tachometer of the previous sample [rad/s]
        sub = self.create_subscription
        sub(JointState, MEASURED + 'joint_state', lambda m: self.add('joint', m.header.stamp, m), STEP_QOS)
        sub(FluidPressure, MEASURED + 'chamber_1_pressure', lambda m: self.add('p1', m.header.stamp, m), STEP_QOS)
        sub(FluidPressure, MEASURED + 'chamber_2_pressure', lambda m: self.add('p2', m.header.stamp, m), STEP_QOS)
        # Consumers by the contract: the controller takes the angle and the flag; f_s_hat is record-only.
        self.join = RigJoin(self, 'fdi', name, [(self.angle_pub, 1), (self.flag_pub, 1), (self.estimate_pub, 0)], {
            'description': 'residual of the measured angle against the tachometer integral (example package)',
            'parameters': {'threshold_deg': math.degrees(self.threshold_rad)}})

    def add(self, part: str, stamp, msg) -> None:
        sample = self.pairing.add(part, stamp_ns(stamp), msg)
        if sample is not None and self.join.rig is not None:
            self.step(stamp, sample['joint'])

    def step(self, stamp, joint: JointState) -> None:
        angle, velocity = joint.position[0], joint.velocity[0]
        if self.estimate is None:
            self.estimate = angle if finite(angle) else None
        elif finite(self.velocity):
            self.estimate += self.join.control_period_s * self.velocity
        self.velocity = velocity
        estimate = math.nan if self.estimate is None else self.estimate
        residual = angle - estimate if finite(angle, estimate) else 0.0
        message = JointState(name=['vane'], position=[estimate])
        message.header.stamp, message.header.frame_id = stamp, FRAME_ID
        self.angle_pub.publish(message)
        self.flag_pub.publish(Bool(data=abs(residual) >= self.threshold_rad))
        self.estimate_pub.publish(Float64(data=residual))


def main(args=None) -> None:
    sys.exit(run(ResidualFdi))


if __name__ == '__main__':
    main()
