"""A foreign publisher for the integrity tests, in a process of its own: a node of another name
on the rig's domain (ROS_DOMAIN_ID) that answers every /ehra/reference sample on a loop topic.

    python rogue_node.py NODE_NAME command VOLTS    # a well-formed valve command of VOLTS
    python rogue_node.py NODE_NAME nan_reading      # a NaN vane reading on the measured joint state

It prints ``ready`` once its endpoints exist and, when stopped (SIGINT or SIGTERM), one JSON
line: ``{"answered": [[monotonic receive time s, reference stamp ns], ...]}``.  Its own
process, so that its executor never competes with the test process (in a thread of pytest it
fell behind by up to 90 % on a loaded machine).
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rclpy  # noqa: E402
from rclpy.executors import ExternalShutdownException  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from ehra_ros.ros import cdr, contract, messages  # noqa: E402
from ehra_ros.ros.qos import QOS_BY_NAME  # noqa: E402


def answer_for(kind: str, argument: str | None):
    """(topic, stamp ns -> raw CDR) of the rogue's answers."""
    if kind == 'command':
        volts = float(argument)
        return contract.VALVE_COMMAND, lambda stamp: messages.encode_command(stamp * 1e-9, volts)
    if kind == 'nan_reading':
        nan = float('nan')
        return contract.MEASURED_JOINT_STATE, lambda stamp: cdr.encode_joint_state(
            stamp, contract.FRAME_ID, (contract.VANE_JOINT,), (nan,), (nan,), (nan,))
    raise SystemExit(f'rogue_node: unknown kind {kind!r}')


def main() -> None:
    node_name, kind, *rest = sys.argv[1:]
    topic, answer = answer_for(kind, rest[0] if rest else None)
    rclpy.init()
    node = rclpy.create_node(node_name)
    step_qos = QOS_BY_NAME[contract.QOS_STEP]
    publisher = node.create_publisher(JointState, topic, step_qos[0])
    answered = []

    def on_reference(raw: bytes) -> None:
        stamp = cdr.read_stamp_ns(raw)   # (independent of the decoders under test)
        publisher.publish(answer(stamp))
        answered.append((time.monotonic(), stamp))

    node.create_subscription(JointState, contract.REFERENCE, on_reference, step_qos[1], raw=True)
    print('ready', flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    print(json.dumps({'answered': answered}), flush=True)


if __name__ == '__main__':
    main()
