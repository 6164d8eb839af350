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

from collections.abc import Callable, Sequence
from typing import Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription

__all__ = ["SubscriptionWaiter"]

#: handler(subscription, message or CDR bytes, message info dict)
Handler = Callable[[Subscription, Any, dict[str, Any]], None]


def _callback(sub: Subscription, msg: Any, info: dict[str, Any]) -> None:
    sub.callback(msg)


class SubscriptionWaiter:
    """Waits on a few subscriptions with one reusable rcl wait set and handles their messages.

    Args:
        context: the rclpy context of the subscriptions.
        subscriptions: the subscriptions to serve.
        handler: called for each message taken, ``handler(sub, msg, info)``; by default the
            subscription's own callback with the message (or its CDR bytes if ``raw``).
    """

    def __init__(
        self, context: Any, subscriptions: Sequence[Subscription], handler: Handler | None = None
    ) -> None:
        self._context = context
        self._handler = handler or _callback
        self._subs: list[Subscription] = []
        self._wait_set: Any = None
        self.set_subscriptions(subscriptions)

    def set_subscriptions(self, subscriptions: Sequence[Subscription]) -> None:
        """Serve these from now on (the wait set is sized once per set of subscriptions)."""
        self._subs = list(subscriptions)
        self._wait_set = _rclpy.WaitSet(len(self._subs), 0, 0, 0, 0, 0, self._context.handle)

    def wait(self, timeout_ns: int) -> int:
        """Block up to ``timeout_ns`` for a message, then take and handle every queued one;
        returns how many were handled."""
        ws = self._wait_set
        ws.clear_entities()
        for sub in self._subs:
            ws.add_subscription(sub.handle)
        ws.wait(timeout_ns)
        ready = ws.get_ready_entities("subscription")
        if not ready:
            return 0
        handled = 0
        handler = self._handler
        for sub in self._subs:
            handle = sub.handle
            if handle.pointer in ready:
                with handle:
                    taken = handle.take_message(sub.msg_type, sub.raw)
                    while taken is not None:
                        handler(sub, taken[0], taken[1])
                        handled += 1
                        taken = handle.take_message(sub.msg_type, sub.raw)
        return handled
