"""The /dualstage/arrivals QoS: a subscriber matched after an arrival still gets it."""

import time

import pytest

pytestmark = pytest.mark.ros


def test_a_late_subscriber_gets_the_arrivals_published_before_it_matched(ros_test_environment):
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from dualstage_common import topics
    from dualstage_common.ros_support import qos_for
    from dualstage_msgs.msg import TargetArrival

    context = Context()
    rclpy.init(context=context)
    try:
        sim = rclpy.create_node('arrivals_sim', context=context)
        pub = sim.create_publisher(TargetArrival, topics.ARRIVALS, qos_for(topics.ARRIVALS))
        for j in range(3):               # published with no subscriber in the graph
            pub.publish(TargetArrival(target_index=10 + j, visit_index=j, tick=100 * j))
        camera = rclpy.create_node('arrivals_camera', context=context)
        got = []
        camera.create_subscription(TargetArrival, topics.ARRIVALS, got.append,
                                   qos_for(topics.ARRIVALS))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(sim)
        executor.add_node(camera)
        deadline = time.monotonic() + 120.0     # guards a hang only; progress ends the wait
        while len(got) < 3 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert [(m.target_index, m.visit_index, m.tick) for m in got] == [
            (10, 0, 0), (11, 1, 100), (12, 2, 200)]
        executor.shutdown()
        sim.destroy_node()
        camera.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
