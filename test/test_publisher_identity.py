"""The SourcedSubscription (ehra_ros.ros.publisher_identity) that realtime nodes switch a loop
topic to when a foreign publisher appears: it must be waited on by the node's executor (it
was not: nothing was ever taken, and the plant centred the valve for the rest of the run) and
give each sample's publisher GID as the graph API lists it."""
from __future__ import annotations

import time

import pytest

pytestmark = pytest.mark.ros


@pytest.mark.parametrize('kind', ['events', 'default'])
def test_a_sourced_subscription_made_while_spinning_takes_every_sample_with_its_gid(kind):
    import rclpy
    from sensor_msgs.msg import JointState

    from ehra_ros.ros.dds_env import pick_free_domain_id
    from ehra_ros.ros.life_cycle import make_executor
    from ehra_ros.ros.publisher_identity import AVAILABLE, make_sourced_subscription
    from ehra_ros.ros.qos import STEP_QOS

    assert AVAILABLE, 'the rcl libraries could not be loaded through ctypes'
    domain_id = pick_free_domain_id()
    contexts = [rclpy.Context(), rclpy.Context()]
    for context in contexts:
        rclpy.init(context=context, domain_id=domain_id)
    try:
        node = rclpy.create_node('sourced_reader', context=contexts[0])
        writer = rclpy.create_node('sourced_writer', context=contexts[1])
        publisher = writer.create_publisher(JointState, '/sourced_test', STEP_QOS)
        executor = make_executor(kind, contexts[0])
        executor.add_node(node)
        received = []
        made = []

        def make() -> None:   # from a callback of the spinning executor, as GraphIo does
            timer.cancel()
            made.append(make_sourced_subscription(node, JointState, '/sourced_test', STEP_QOS,
                                                  lambda raw, gid: received.append((raw, gid))))
        timer = node.create_timer(0.05, make)
        deadline = time.monotonic() + 10
        while not (made and made[0].get_publisher_count() == 1 and publisher.get_subscription_count() == 1):
            assert time.monotonic() < deadline, 'the sourced subscription never matched the publisher'
            executor.spin_once(timeout_sec=0.01)
        for index in range(50):
            message = JointState()
            message.name = [f'sample_{index}']
            publisher.publish(message)
        while len(received) < 50 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        assert len(received) == 50
        gid = bytes(writer.get_publishers_info_by_topic('/sourced_test')[0].endpoint_gid)
        assert {sample_gid for _, sample_gid in received} == {gid}
        from rclpy.serialization import deserialize_message
        assert [deserialize_message(raw, JointState).name[0] for raw, _ in received] == \
            [f'sample_{index}' for index in range(50)]
        made[0].destroy()
        executor.shutdown()
    finally:
        for context in contexts:
            rclpy.try_shutdown(context=context)
