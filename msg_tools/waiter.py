"""Serve a few subscriptions from one reusable rcl wait set, without an executor.

An rclpy executor rebuilds a wait set over every entity of its nodes (subscriptions, timers,
services, guard conditions) for each callback it runs: about 200-330 µs here, three or more
times per 1 kHz step. A loop that only needs its subscriptions waits on them directly and takes
everything queued at each wake-up; the few timers and services it also has are served by an
occasional ``executor.spin_once(timeout_sec=0)``. `apc_sim`, the benchmarks and the test
probes use this (`apc_record` does not: with it, 12 and 133 messages were lost in two 60 s
realtime runs where the executor loop lost none).
"""

from __future__ import annotations

from collections.abc import Sequence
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
        returns how many were handled.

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
        return handled
