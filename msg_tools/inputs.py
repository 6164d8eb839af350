"""A node's input subscriptions, moved to a fresh DDS participant when they stay deaf.

Measured here (``python -m benchmarks.restart_deafness --busy``, README's reliability table):
when a node is SIGKILLed and started again while a publisher keeps running, the new process's
subscriptions sometimes never receive a sample from that publisher (1-3 restarts in 10-30 with
a core busy, 0 of 20 on a quiet machine), for good: past the dead participant's lease, while
a third process hears the same publisher. It is Fast DDS 2.14's shared-memory transport after a
crashed participant (eProsima/Fast-DDS#5469, #5053, both open). What cured it in every trial
(6 of 6 deaf restarts; 0 of 40 left deaf) is taking the same subscriptions through a second
participant of the same process: a new rclpy ``Context``, with a hidden node
``_<name>_inputs<k>`` in it (k: the move).

`Inputs` does that, and only when it must: the watched topic (the one that paces the node) has
never delivered a sample since the subscriptions were created, while the ROS graph has shown a
publisher of it for ``reconnect_after`` [s] without a break. The new subscriptions replace the
old ones (destroyed: they never delivered anything, so nothing is lost); the next move, if the
new ones stay silent too, waits twice as long (up to `MAX_DELAY_S`, or ``reconnect_after`` if
longer). A move that fails (rcl refuses the new context) keeps the old subscriptions, says why,
and is tried again after the next, doubled, wait: it never raises. A publisher that is alive but
silent (a sim paused mid-run when this node starts; before its first step `apc_sim` re-sends
state 0 every 0.1 s) costs one needless move after ``reconnect_after``, then longer and longer
waits: harmless, and counted like a real one (`reconnects`).

No rclpy import at module level (`msg_tools` stays importable without it); the node calls
`check` from its service turn (every few ms, not per message).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["MAX_DELAY_S", "InputSpec", "Inputs"]

#: The longest wait [s] between two moves of silent inputs (the wait doubles after each move;
#: a longer ``reconnect_after`` is its own cap).
MAX_DELAY_S = 60.0


@dataclass(frozen=True)
class InputSpec:
    """One input subscription.

    Attributes:
        msg_type: the message class.
        topic: topic name (resolved by the node: remappings apply).
        callback: gets the message, or its CDR bytes if ``raw``.
        qos: the rclpy ``QoSProfile``.
        raw: take the CDR bytes instead of a message object.
    """

    msg_type: type
    topic: str
    callback: Callable[[Any], None]
    qos: Any
    raw: bool = True


class Inputs:
    """The input subscriptions of ``node``, served by one `SubscriptionWaiter`.

    Args:
        node: the rclpy node that owns them first.
        specs: the subscriptions, in the order the waiter takes them.
        watch: index in ``specs`` of the topic whose silence triggers a move.
    """

    def __init__(self, node: Any, specs: Sequence[InputSpec], watch: int) -> None:
        from msg_tools.waiter import SubscriptionWaiter

        self._node = node
        self._specs = list(specs)
        self._watch = watch
        self._heard = False
        self.subscriptions = self._create(node)
        #: Serves `subscriptions` (rebuilt by a move: read it after each `check`).
        self.waiter = SubscriptionWaiter(node.context, self.subscriptions)
        self._published_since: float | None = None  # monotonic [s]: publisher seen, nothing heard
        self._factor = 1.0  # the wait before the next move, in units of reconnect_after
        self._spare: tuple[Any, Any] | None = None  # (context, node) of the last move
        #: How many times the inputs were moved to a new participant.
        self.reconnects = 0

    def _create(self, node: Any) -> list[Any]:
        subs = []
        for k, spec in enumerate(self._specs):
            callback = spec.callback
            if k == self._watch:
                callback = self._heard_wrapper(callback)
            subs.append(node.create_subscription(spec.msg_type, spec.topic, callback, spec.qos,
                                                 raw=spec.raw))
        return subs

    def _heard_wrapper(self, callback: Callable[[Any], None]) -> Callable[[Any], None]:
        def heard(data: Any) -> None:
            self._heard = True
            callback(data)

        return heard

    @property
    def heard(self) -> bool:
        """The watched topic delivered a sample through the current subscriptions."""
        return self._heard

    def check(self, now: float, reconnect_after: float) -> str:
        """Move the inputs to a new participant if they must; returns why ("" if not moved).

        Args:
            now: monotonic time [s].
            reconnect_after: silence [s] with a publisher present that triggers a move; 0: never.
        """
        if self._heard or reconnect_after <= 0.0:
            return ""
        topic = self.subscriptions[self._watch].topic_name
        if self._node.count_publishers(topic) == 0:
            self._published_since = None
            return ""
        if self._published_since is None:
            self._published_since = now
            return ""
        silent = now - self._published_since
        if silent < min(reconnect_after * self._factor, max(reconnect_after, MAX_DELAY_S)):
            return ""
        matched = self.subscriptions[self._watch].get_publisher_count()
        self._published_since = None
        self._factor *= 2.0
        why = f"nothing received on {topic} for {silent:.1f} s while it has a publisher " \
              f"({matched} matched)"
        try:
            self._move()
        except Exception as exc:  # noqa: BLE001 - rcl's errors; the old inputs stay in use
            return f"{why}: could not take the inputs through a new DDS participant ({exc})"
        return (f"{why}: inputs taken through a new DDS participant (a Fast DDS shared-memory "
                "defect after a crashed participant; see the README's reliability table)")

    def _move(self) -> None:
        import rclpy
        from rclpy.context import Context

        from msg_tools.waiter import SubscriptionWaiter

        old = self.subscriptions
        specs = [InputSpec(s.msg_type, sub.topic_name, s.callback, s.qos, s.raw)
                 for s, sub in zip(self._specs, old, strict=True)]
        context = Context()
        try:
            rclpy.init(context=context, domain_id=self._node.context.get_domain_id())
            spare = rclpy.create_node(f"_{self._node.get_name()}_inputs{self.reconnects + 1}",
                                      context=context, start_parameter_services=False)
            self._specs = specs
            subscriptions = self._create(spare)
            waiter = SubscriptionWaiter(context, subscriptions)
        except BaseException:
            context.try_shutdown()  # its node and subscriptions go with it
            raise
        self.subscriptions, self.waiter = subscriptions, waiter
        if self._spare is None:  # the node's own; a spare's go with it
            for sub in old:
                self._node.destroy_subscription(sub)
        self._close_spare()
        self._spare = (context, spare)
        self._heard = False
        self.reconnects += 1

    def _close_spare(self) -> None:
        if self._spare is None:
            return
        context, spare = self._spare
        self._spare = None
        try:
            spare.destroy_node()
        finally:
            context.try_shutdown()

    def close(self) -> None:
        """Destroy the participant of the last move, if any (the node's own goes with it)."""
        self._close_spare()
