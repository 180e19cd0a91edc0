"""Live retuning of the fault_injector node through its parameters (ros2 param set)."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip('rclpy', reason='rclpy (ROS 2) is not importable in this Python')

from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from ehra_ros import topics  # noqa: E402
from ehra_ros.ros_common import STEP_QOS  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / 'config'


def spin_until(executor, condition, timeout_s=20.0):
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return condition()


def test_faults_are_switched_and_retuned_live_and_bad_values_rejected(ros_domain_id):
    injector = subprocess.Popen([sys.executable, '-m', 'ehra_ros.nodes.fault_injector_node', '--ros-args',
                                 '--params-file', str(CONFIG / 'rig.yaml'), '-p', 'scenario:=case1',
                                 '-p', 'recording:=false'], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    node = rclpy.create_node('injector_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        raw_pub = node.create_publisher(Float64MultiArray, topics.RAW_SENSORS, STEP_QOS)
        measured = []
        node.create_subscription(Float64MultiArray, topics.MEASURED_SENSORS,
                                 lambda msg: measured.append(list(msg.data)), STEP_QOS)
        client = node.create_client(SetParameters, '/fault_injector/set_parameters')
        assert spin_until(executor, lambda: client.service_is_ready() and raw_pub.get_subscription_count() > 0), \
            'fault_injector did not come up'

        def set_parameters(**values):
            request = SetParameters.Request(parameters=[
                Parameter(name, value=value).to_parameter_msg() for name, value in values.items()])
            future = client.call_async(request)
            assert spin_until(executor, future.done)
            return future.result().results

        def measured_angle(sample_time_s, angle_rad=0.1):
            count = len(measured)
            raw_pub.publish(Float64MultiArray(data=[sample_time_s, angle_rad, 0.0, 5.05e6, 5.05e6]))
            assert spin_until(executor, lambda: len(measured) > count)
            return measured[-1][1]

        assert measured_angle(1.0) == 0.1                       # case 1: the fault starts at 4 s
        results = set_parameters(**{'sensor_fault.onset_s': -2.0})
        assert not results[0].successful and 'onset_s' in results[0].reason   # out of range: rejected
        assert measured_angle(2.0) == 0.1                       # ... and nothing changed
        results = set_parameters(**{'sensor_fault.onset_s': 1.5})
        assert results[0].successful
        assert measured_angle(3.0) > 0.1                        # the retuned fault is on at 3 s
        assert set_parameters(**{'sensor_fault.enabled': False})[0].successful
        assert measured_angle(3.5) == 0.1                       # switched off live
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
        injector.terminate()
        injector.wait(timeout=20)
