"""A node of a tool's own, on a domain of its choosing, to watch and steer a running system.

`apc_bringup`, the benchmarks and the soak run each need the same thing next to the nodes they
start: their own rclpy context (so that the domain is theirs and shutting down touches nothing
else), one node, a single-threaded executor they spin when they choose to, and blocking service
calls with a timeout. `Watcher` is that; subclasses add their subscriptions and clients.
"""

from __future__ import annotations

import time
from typing import Any

from msg_tools.dds import use_package_profile

__all__ = ["IDEMPOTENT_SERVICES", "RESEND_S", "Watcher"]

#: Service types whose request may be sent twice with the effect of once (`call_client`).
IDEMPOTENT_SERVICES = frozenset({"SetBool", "GetParameters", "SetParameters",
                                 "ListParameters", "DescribeParameters", "GetParameterTypes"})
RESEND_S = 1.0  #: [s] between two sends of an unanswered idempotent request


class Watcher:
    """An rclpy context, a node and an executor of their own.

    Args:
        name: node name.
        domain_id: ROS_DOMAIN_ID of the context (the environment's is not read).

    Attributes:
        context, node, executor: the rclpy objects, for subclasses to add entities to.
    """

    def __init__(self, name: str, domain_id: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self._rclpy = rclpy
        self.context = Context()
        use_package_profile()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin(self, seconds: float, period: float = 0.05) -> None:
        """Serve callbacks for ``seconds`` [s] (each wait at most ``period`` [s])."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(period, max(0.0, deadline - time.monotonic())))

    def call_client(self, client: Any, request: Any, timeout: float = 5.0,
                    resend_every: float | None = None) -> Any:
        """Call a service and wait; the response, or None if the service was not up within
        ``timeout`` [s] or did not answer within ``timeout`` [s] more.

        ``resend_every`` [s]: send the request again whenever that long passed without an
        answer; the default does so every `RESEND_S` for the services that may be asked twice
        (`IDEMPOTENT_SERVICES`) and never for the others. A server answers over a writer that
        must first match this client's reader: rmw_fastrtps waits a moment for that match,
        then drops the answer ("failed to send response (timeout): client will not receive
        response"), which happens on a loaded machine although the service looked ready here.
        """
        if resend_every is None and (
                type(request).__name__.removesuffix("_Request") in IDEMPOTENT_SERVICES):
            resend_every = RESEND_S
        deadline = time.monotonic() + timeout
        while not client.service_is_ready() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        if not client.service_is_ready():
            return None
        futures = [client.call_async(request)]
        sent = time.monotonic()
        deadline = sent + timeout
        while time.monotonic() < deadline:
            done = next((f for f in futures if f.done()), None)
            if done is not None:
                return done.result()
            if resend_every and time.monotonic() - sent >= resend_every:
                futures.append(client.call_async(request))
                sent = time.monotonic()
            self.executor.spin_once(timeout_sec=0.02)
        done = next((f for f in futures if f.done()), None)
        return None if done is None else done.result()

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)
