"""A user's controller for the ehra_ros rig: PID with sensor-fault compensation (the paper's
PIDC), written against the rig's topic contract only (rclpy and standard messages).

Per sample (all stamped with the sample's sim time, paired by header.stamp):
  in   /ehra/sensors/measured/joint_state          sensor_msgs/JointState  vane position y [rad]
       /ehra/sensors/measured/chamber_{1,2}_pressure sensor_msgs/FluidPressure (unused by a PID)
       /ehra/reference                               sensor_msgs/JointState  q_d [rad]
       /ehra/fdi/estimated_angle                     sensor_msgs/JointState  x_hat_1 [rad]
       /ehra/fdi/fault_flag                          std_msgs/Bool, the k-th belongs to the k-th estimate
  out  /ehra/valve_command                           sensor_msgs/JointState  name [servo_valve], effort [u V]

  x = x_hat_1 if the FDI flags a sensor fault, else y   (eq 23 of the paper)
  e = q_d - x,  u = kp e + ki sum(e T) + kd (e - e_prev) / T,  saturated at +-saturation_V

Run:  ros2 run my_pid_controller controller   (after `scripts/run_rig.sh --external controller`)
"""
from __future__ import annotations

import collections
import sys

from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Bool

from .rig_join import FRAME_ID, STEP_QOS, RigJoin, StampPairing, finite, run, stamp_ns

MEASURED = '/ehra/sensors/measured/'


class PidController(Node):
    def __init__(self):
        super().__init__('my_pid_controller')
        self.name_ = self.declare_parameter('name', 'my_pid').value
        self.kp = self.declare_parameter('kp', 50.0).value          # [V/rad]   the paper's PID gains
        self.ki = self.declare_parameter('ki', 10.0).value          # [V/(rad s)]
        self.kd = self.declare_parameter('kd', 1.3).value           # [V s/rad]
        self.saturation_V = self.declare_parameter('saturation_V', 10.0).value
        self.integral, self.previous_error, self.command_V = 0.0, None, 0.0
        self.command_pub = self.create_publisher(JointState, '/ehra/valve_command', STEP_QOS)
        self.pairing = StampPairing(('angle', 'p1', 'p2', 'reference', 'estimate', 'flag'))
        self.estimate_stamps, self.flags = collections.deque(), collections.deque()
        sub = self.create_subscription
        sub(JointState, MEASURED + 'joint_state', lambda m: self.add('angle', m.header.stamp, m.position[0]), STEP_QOS)
        sub(FluidPressure, MEASURED + 'chamber_1_pressure', lambda m: self.add('p1', m.header.stamp, m.fluid_pressure),
            STEP_QOS)
        sub(FluidPressure, MEASURED + 'chamber_2_pressure', lambda m: self.add('p2', m.header.stamp, m.fluid_pressure),
            STEP_QOS)
        sub(JointState, '/ehra/reference', lambda m: self.add('reference', m.header.stamp, m.position[0]), STEP_QOS)
        sub(JointState, '/ehra/fdi/estimated_angle', self.on_estimate, STEP_QOS)
        sub(Bool, '/ehra/fdi/fault_flag', self.on_flag, STEP_QOS)
        # The valve command's consumer is the plant (1 subscriber, plus the recorder).
        self.join = RigJoin(self, 'controller', self.name_, [(self.command_pub, 1)], {
            'description': 'PID with sensor-fault compensation from the FDI flag (example package)',
            'parameters': {'kp': self.kp, 'ki': self.ki, 'kd': self.kd, 'saturation_V': self.saturation_V}})

    def on_estimate(self, msg: JointState) -> None:
        self.estimate_stamps.append(msg.header.stamp)
        self.add('estimate', msg.header.stamp, msg.position[0])
        self.pair_flags()

    def on_flag(self, msg: Bool) -> None:
        self.flags.append(msg.data)
        self.pair_flags()

    def pair_flags(self) -> None:
        while self.estimate_stamps and self.flags:
            self.add('flag', self.estimate_stamps.popleft(), self.flags.popleft())

    def add(self, part: str, stamp, value) -> None:
        sample = self.pairing.add(part, stamp_ns(stamp), value)
        if sample is not None:
            self.compute(stamp, sample)

    def compute(self, stamp, sample: dict) -> None:
        position = sample['estimate'] if sample['flag'] else sample['angle']
        if self.join.rig is not None and finite(position, sample['reference']):
            period = self.join.control_period_s
            error = sample['reference'] - position
            self.integral += period * error
            rate = 0.0 if self.previous_error is None else (error - self.previous_error) / period
            self.previous_error = error
            u = self.kp * error + self.ki * self.integral + self.kd * rate
            self.command_V = min(max(u, -self.saturation_V), self.saturation_V)
        # else: a NaN read-out holds the last command
        command = JointState(name=['servo_valve'], effort=[self.command_V])
        command.header.stamp, command.header.frame_id = stamp, FRAME_ID
        self.command_pub.publish(command)


def main(args=None) -> None:
    sys.exit(run(PidController))


if __name__ == '__main__':
    main()
