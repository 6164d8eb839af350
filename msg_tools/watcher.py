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

__all__ = ["Watcher"]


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

    def call_client(self, client: Any, request: Any, timeout: float = 5.0) -> Any:
        """Call a service and wait; the response, or None if the service was not up within
        ``timeout`` [s] or did not answer within ``timeout`` [s] more."""
        deadline = time.monotonic() + timeout
        while not client.service_is_ready() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        if not client.service_is_ready():
            return None
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)
        return future.result() if future.done() else None

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)
