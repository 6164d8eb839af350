"""Inputs: subscriptions that a publisher never reaches are taken through a new participant.

The Fast DDS defect itself (a restarted process deaf to a running publisher) cannot be caused on
demand; what can be made deterministic is the trigger and the move: a publisher that exists on
the graph but sends nothing looks the same to the subscribing node. The clock given to `check` is
the test's, so the timing is exact.
"""

from __future__ import annotations

import time

import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from msg_tools.inputs import MAX_DELAY_S, Inputs, InputSpec
from msg_tools.watcher import Watcher

pytestmark = pytest.mark.ros

QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def _spin_until(watcher: Watcher, condition, timeout: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        watcher.spin(0.01)
    return condition()


@pytest.fixture
def pair(domain_id):
    node_side, sender = Watcher("listener", domain_id), Watcher("sender", domain_id)
    got: dict[str, list[str]] = {"/heard": [], "/other": []}
    inputs = Inputs(node_side.node, [
        InputSpec(String, "/other", lambda m: got["/other"].append(m.data), QOS, raw=False),
        InputSpec(String, "/heard", lambda m: got["/heard"].append(m.data), QOS, raw=False),
    ], watch=1)
    try:
        yield node_side, sender, inputs, got
    finally:
        inputs.close()
        sender.close()
        node_side.close()


def test_no_move_without_a_publisher_and_none_when_disabled(pair):
    node_side, sender, inputs, _ = pair
    for now in (0.0, 10.0, 1000.0):
        assert inputs.check(now, 0.5) == ""
    sender.node.create_publisher(String, "/heard", QOS)
    assert _spin_until(node_side, lambda: node_side.node.count_publishers("/heard") == 1)
    for now in (0.0, 10.0, 1000.0):
        assert inputs.check(now, 0.0) == ""  # 0: never
    assert inputs.reconnects == 0


def test_a_publisher_that_never_reaches_the_inputs_moves_them_and_they_still_work(pair):
    node_side, sender, inputs, got = pair
    pub = sender.node.create_publisher(String, "/heard", QOS)
    other = sender.node.create_publisher(String, "/other", QOS)
    assert _spin_until(node_side, lambda: node_side.node.count_publishers("/heard") == 1)
    first = inputs.subscriptions

    # A publisher seen at t = 100 s, nothing heard: moved once 0.5 s have passed, not before.
    assert inputs.check(100.0, 0.5) == ""
    assert inputs.check(100.4, 0.5) == ""
    reason = inputs.check(100.6, 0.5)
    assert "/heard" in reason and "new DDS participant" in reason
    assert inputs.reconnects == 1
    moved = inputs.subscriptions
    assert [s.topic_name for s in moved] == ["/other", "/heard"]
    assert all(s not in node_side.node.subscriptions for s in moved)  # on the spare node
    assert all(s not in node_side.node.subscriptions for s in first)  # the deaf ones are gone
    assert _spin_until(node_side, lambda: node_side.node.count_subscribers("/heard") == 1)

    # Still silent: the next move waits twice as long (1 s), and the first spare goes.
    assert inputs.check(200.0, 0.5) == ""
    assert inputs.check(200.9, 0.5) == ""
    assert inputs.check(201.1, 0.5) != ""
    assert inputs.reconnects == 2 and inputs.subscriptions is not moved

    # The moved subscriptions deliver, through the waiter the node must use now.
    assert _spin_until(sender, lambda: pub.get_subscription_count() == 1
                       and other.get_subscription_count() == 1)
    deadline = time.monotonic() + 20.0
    while not (got["/heard"] and got["/other"]) and time.monotonic() < deadline:
        other.publish(String(data="o"))
        pub.publish(String(data="h"))
        inputs.waiter.wait(100_000_000)
    assert got["/heard"] and got["/other"], got
    assert inputs.heard
    for now in (300.0, 400.0, 10_000.0):  # once heard, never moved again
        assert inputs.check(now, 0.5) == ""
    assert inputs.reconnects == 2


def _waits_between_moves(pair, reconnect_after: float, moves: int) -> list[float]:
    """The silences [s] after which ``moves`` successive moves happen (1 s clock steps)."""
    node_side, sender, inputs, _ = pair
    sender.node.create_publisher(String, "/heard", QOS)
    assert _spin_until(node_side, lambda: node_side.node.count_publishers("/heard") == 1)
    t, waits = 0.0, []
    for _ in range(moves):
        start = t
        assert inputs.check(t, reconnect_after) == ""
        while not inputs.check(t, reconnect_after):
            t += 1.0
        waits.append(t - start)
        t += 1.0
    return waits


def test_the_wait_doubles_up_to_its_cap(pair):
    assert _waits_between_moves(pair, 20.0, 4) == [20.0, 40.0, MAX_DELAY_S, MAX_DELAY_S]


def test_a_reconnect_after_longer_than_the_cap_is_its_own_cap(pair):
    assert _waits_between_moves(pair, 120.0, 2) == [120.0, 120.0]


def test_a_move_that_fails_keeps_the_old_inputs_says_why_and_is_tried_again(pair, monkeypatch):
    import rclpy

    node_side, sender, inputs, got = pair
    pub = sender.node.create_publisher(String, "/heard", QOS)
    assert _spin_until(node_side, lambda: node_side.node.count_publishers("/heard") == 1)
    first = inputs.subscriptions

    def refuse(*_: object, **__: object) -> None:
        raise RuntimeError("refused by the test")

    monkeypatch.setattr(rclpy, "create_node", refuse)
    assert inputs.check(0.0, 0.5) == ""
    reason = inputs.check(0.6, 0.5)
    assert "could not take the inputs" in reason and "refused by the test" in reason
    assert inputs.reconnects == 0 and inputs.subscriptions is first
    assert all(s in node_side.node.subscriptions for s in first)
    monkeypatch.undo()
    assert inputs.check(1.0, 0.5) == ""
    assert inputs.check(1.9, 0.5) == ""  # the wait doubled: 1 s
    assert "inputs taken through a new DDS participant" in inputs.check(2.1, 0.5)
    assert inputs.reconnects == 1
    assert _spin_until(sender, lambda: pub.get_subscription_count() == 1)
    deadline = time.monotonic() + 20.0
    while not got["/heard"] and time.monotonic() < deadline:
        pub.publish(String(data="h"))
        inputs.waiter.wait(100_000_000)
    assert got["/heard"]
