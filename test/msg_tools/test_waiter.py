"""msg_tools.waiter.SubscriptionWaiter: messages taken and handled from one wait set, and a
wake-up that handled nothing yields the core (so that an equal-priority SCHED_FIFO receive
thread on the same core can complete the delivery the loop waits for)."""

from __future__ import annotations

import time

import pytest

import msg_tools.waiter as waiter_module

pytestmark = pytest.mark.ros


@pytest.fixture
def pair(domain_id: int):
    """A node with a publisher and a subscription on one topic, in a private context."""
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Int32

    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node("waiter_test", context=context)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    got: list[int] = []
    pub = node.create_publisher(Int32, "/waiter_test", qos)
    sub = node.create_subscription(Int32, "/waiter_test", lambda m: got.append(m.data), qos)
    deadline = time.monotonic() + 10.0
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    yield context, pub, sub, got, Int32
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def test_a_wake_up_that_handled_nothing_yields_and_one_that_handled_does_not(
        pair, monkeypatch) -> None:
    context, pub, sub, got, Int32 = pair
    yields = []
    monkeypatch.setattr(waiter_module, "sched_yield", lambda: yields.append(1))
    waiter = waiter_module.SubscriptionWaiter(context, [sub])

    assert waiter.wait(1_000_000) == 0  # nothing published: a timeout
    assert len(yields) == 1

    pub.publish(Int32(data=7))
    pub.publish(Int32(data=8))
    handled, empty = 0, 0
    deadline = time.monotonic() + 5.0
    while handled < 2 and time.monotonic() < deadline:
        n = waiter.wait(100_000_000)
        handled += n
        empty += n == 0
    assert got == [7, 8]
    assert len(yields) == 1 + empty  # the wake-ups that took messages did not yield
