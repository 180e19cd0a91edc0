"""A foreign process for the start-up handshake tests, in a process of its own on the rig's
domain (ROS_DOMAIN_ID):

    python startup_intruder.py [--subscribe] [--invalid] [--as-roles] [--period S] [ROLE ...]

For each ROLE it publishes a latched announcement on /ehra/run_info (valid, or with
``--invalid`` of contract version 1), from one node named ``evil`` or, with ``--as-roles``,
from a node named as the role itself; with ``--subscribe`` a node ``evil_subscriber``
subscribes to every step topic and /clock as the recorder does (reliable).  It prints
``ready`` once its endpoints exist and runs until SIGINT/SIGTERM.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rclpy  # noqa: E402
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from ehra_ros.ros import contract  # noqa: E402
from ehra_ros.ros.messages import import_message_class  # noqa: E402
from ehra_ros.ros.qos import LATCHED_QOS, QOS_BY_NAME  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument('roles', nargs='*')
    parser.add_argument('--subscribe', action='store_true')
    parser.add_argument('--invalid', action='store_true')
    parser.add_argument('--as-roles', action='store_true')
    parser.add_argument('--period', type=float, default=0.001)
    args = parser.parse_args()
    rclpy.init()
    executor = SingleThreadedExecutor()
    nodes = {}

    def node(name: str):
        if name not in nodes:
            nodes[name] = rclpy.create_node(name)
            executor.add_node(nodes[name])
        return nodes[name]

    keep = []
    for role in args.roles:
        publisher = node(role if args.as_roles else 'evil').create_publisher(String, contract.RUN_INFO, LATCHED_QOS)
        publisher.publish(String(data=json.dumps({
            'node': role, 'name': f'not_{role}', 'contract_version': 1 if args.invalid else contract.CONTRACT_VERSION,
            'rig': {'control_period_s': args.period}})))
        keep.append(publisher)
    if args.subscribe:
        subscriber = node('evil_subscriber')
        for topic in (*contract.STEP_TOPICS, contract.CLOCK):
            entry = contract.topic(topic)
            keep.append(subscriber.create_subscription(import_message_class(entry.msgtype), topic, lambda raw: None,
                                                       QOS_BY_NAME[entry.qos][1], raw=True))
    print('ready', flush=True)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for each in nodes.values():
            each.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
