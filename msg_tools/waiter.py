"""Serve a few subscriptions from one reusable rcl wait set, without an executor.

An rclpy executor rebuilds a wait set over every entity of its nodes (subscriptions, timers,
services, guard conditions) for each callback it runs: about 200-330 µs here, three or more
times per 1 kHz step. A loop that only needs its subscriptions waits on them directly and takes
everything queued at each wake-up; the few timers and services it also has are served by an
occasional ``executor.spin_once(timeout_sec=0)``. `apc_sim`, `apc_controller`, the
benchmarks and the test probes use this (`apc_record` takes on a timer of its own instead).
"""

from __future__ import annotations

from collections.abc import Sequence
from os import sched_yield
from typing import Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription

__all__ = ["SubscriptionWaiter"]


class SubscriptionWaiter:
    """Waits on a few subscriptions with one reusable rcl wait set and runs their callbacks.

    Args:
        context: the rclpy context of the subscriptions.
        subscriptions: the subscriptions to serve (their callbacks get the message, or its CDR
            bytes for a ``raw`` subscription).
    """

    def __init__(self, context: Any, subscriptions: Sequence[Subscription]) -> None:
        self._subs = list(subscriptions)
        self._wait_set = _rclpy.WaitSet(len(self._subs), 0, 0, 0, 0, 0, context.handle)

    def wait(self, timeout_ns: int, wake_on: Sequence[Subscription] | None = None) -> int:
        """Block up to ``timeout_ns`` for a message, then take and handle every queued one;
        returns how many were handled. A wake-up that handled nothing yields the core
        (``sched_yield``): under SCHED_FIFO, pinned with the middleware's receive threads at the
        same priority, a loop that woke before a delivery was takeable would otherwise poll on
        while the receive thread that completes it waited behind it (`make soak`, 2026-12-25:
        the controller heard no state for minutes in about one start in four).

        ``wake_on``: only these subscriptions wake the wait (default: all); after it, the
        others are taken from too. A loop that needs several topics of one step wakes once, on
        the one published last, instead of once per topic.
        """
        ws = self._wait_set
        ws.clear_entities()
        for sub in self._subs if wake_on is None else wake_on:
            ws.add_subscription(sub.handle)
        ws.wait(timeout_ns)
        ready = ws.get_ready_entities("subscription")
        if not ready:
            sched_yield()
            return 0
        handled = 0
        for sub in self._subs:
            handle = sub.handle
            if wake_on is None and handle.pointer not in ready:
                continue
            with handle:
                taken = handle.take_message(sub.msg_type, sub.raw)
                while taken is not None:
                    sub.callback(taken[0])
                    handled += 1
                    taken = handle.take_message(sub.msg_type, sub.raw)
        if not handled:
            sched_yield()
        return handled


class ClockReader:
    """The newest ``/clock``, read on demand: no Python callback per message.

    ``/clock`` comes every simulator step (1 kHz); a node that only needs "what time is it
    now" (a push scheduled from now, a time jump, is a simulator there) reads it when it needs
    it. The subscription (raw, keep-last 1) lives on a hidden node of its own in ``context``
    (``_<name>``), outside the executors: the middleware keeps the newest sample, and `poll`
    takes it.
    """

    def __init__(self, context: Any, name: str) -> None:
        import rclpy
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        self._node = rclpy.create_node(f"_{name}", context=context)
        self._sub = self._node.create_subscription(
            Clock, "/clock", lambda _: None,
            QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT), raw=True)

    def poll(self) -> int | None:
        """Sim time [ns] of the newest /clock received since the last call, or None."""
        from msg_tools.cdr import clock_from_cdr
        from msg_tools.conversions import ConversionError

        newest = None
        handle = self._sub.handle
        with handle:
            taken = handle.take_message(self._sub.msg_type, True)
            while taken is not None:
                try:
                    newest = clock_from_cdr(taken[0])
                except ConversionError:
                    pass
                taken = handle.take_message(self._sub.msg_type, True)
        return newest

    def close(self) -> None:
        self._node.destroy_node()
