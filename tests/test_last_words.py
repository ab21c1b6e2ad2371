"""A stopping node's last messages are waited for (acknowledged) before it is destroyed."""

import pytest

pytestmark = pytest.mark.ros


class FakePublisher:
    """Records the wait it was given; acknowledges or not, after `takes_s` of the deadline."""

    def __init__(self, clock, acked=True, takes_s=0.0):
        self.clock, self.acked, self.takes_s = clock, acked, takes_s
        self.waits_s = []

    def wait_for_all_acked(self, timeout):
        waited = timeout.nanoseconds * 1e-9
        self.waits_s.append(waited)
        self.clock[0] += min(waited, self.takes_s)
        return self.acked and self.takes_s <= waited


class FakeNode:
    def __init__(self, publishers):
        self.publishers = iter(publishers)   # rclpy's Node.publishers is an iterator too


@pytest.fixture
def clock(monkeypatch):
    from dualstage_common import ros_support
    now = [100.0]
    monkeypatch.setattr(ros_support.time, 'monotonic', lambda: now[0])
    return now


def test_every_publisher_is_waited_for_within_one_deadline(clock):
    from dualstage_common.ros_support import wait_for_delivery
    slow = FakePublisher(clock, takes_s=0.75)
    rest = FakePublisher(clock, takes_s=0.1)
    assert wait_for_delivery(FakeNode([slow, rest]), 1.0) is True
    assert slow.waits_s == [pytest.approx(1.0)]
    assert rest.waits_s == [pytest.approx(0.25)]  # what the first left of the deadline


def test_an_unacknowledged_publisher_is_reported_and_the_wait_stays_bounded(clock):
    from dualstage_common.ros_support import wait_for_delivery
    gone = FakePublisher(clock, takes_s=5.0)      # its reader never answers
    after = FakePublisher(clock)
    assert wait_for_delivery(FakeNode([gone, after]), 1.0) is False
    assert clock[0] == pytest.approx(101.0)       # the wait ended at the deadline
    assert after.waits_s == [0.0]                 # checked, not waited for


def test_a_real_publisher_without_readers_is_acknowledged_at_once():
    import rclpy
    from rclpy.context import Context

    from dualstage_common import topics
    from dualstage_common.ros_support import qos_for, wait_for_delivery
    from dualstage_msgs.msg import GovernorEvent
    context = Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('last_words', context=context)
        pub = node.create_publisher(GovernorEvent, topics.EVENTS, qos_for(topics.EVENTS))
        pub.publish(GovernorEvent())
        assert wait_for_delivery(node, 1.0) is True
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
