"""The latency floor: a two-process JointState ping-pong over the same middleware.

``python -m benchmarks.pingpong`` is the echo: a plain rclpy node (``rclpy.spin``) that answers
every ``/bench/ping`` JointState with the same message on ``/bench/pong``. The pinger runs in
the benchmark process and waits on its subscription with the simulator's own wait-set loop
(`msg_tools.waiter.SubscriptionWaiter`), so that the round trip is the state -> command
latency of a controller that computes nothing.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def echo_main() -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node("bench_echo")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(JointState, "/bench/pong", qos)
    node.create_subscription(JointState, "/bench/ping", pub.publish, qos)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def round_trips_us(env: dict[str, str], domain_id: int, log_dir: Path, count: int,
                   wakeup_latency: int = 0) -> np.ndarray:
    """``count`` round trips [µs] against an echo process started here (then stopped), with
    the CPU wake-up latency request of the nodes' default held meanwhile (``wakeup_latency``
    [µs], -1: none; `msg_tools.realtime.hold_wakeup_latency`): the floor is measured as the
    loop runs."""
    import rclpy
    from rclpy.context import Context
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from msg_tools.realtime import hold_wakeup_latency
    from msg_tools.waiter import SubscriptionWaiter

    log_dir.mkdir(parents=True, exist_ok=True)
    log = open(log_dir / "echo.log", "wb")  # noqa: SIM115
    echo = subprocess.Popen([sys.executable, "-m", "benchmarks.pingpong"], env=env, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)  # fmt: skip
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node("bench_ping", context=context)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(JointState, "/bench/ping", qos)
    got: list[int] = []
    sub = node.create_subscription(JointState, "/bench/pong",
                                   lambda m: got.append(m.header.stamp.nanosec), qos)  # fmt: skip
    waiter = SubscriptionWaiter(context, [sub])
    msg = JointState()
    msg.name = ["ankle_roll", "ankle_pitch", "knee", "hip_pitch", "hip_roll"]
    msg.position = msg.velocity = msg.effort = [0.1, 0.2, 0.3, 0.4, 0.5]
    out = []
    try:
        hold_wakeup_latency(wakeup_latency)  # refused: the floor is what the nodes get then too
        deadline = time.monotonic() + 30.0
        while (pub.get_subscription_count() < 1 or sub.get_publisher_count() < 1) and \
                time.monotonic() < deadline:  # fmt: skip
            waiter.wait(10_000_000)
        # Warm-up until the echo answers, then the timed round trips.
        k = 0
        for timed in (False, True):
            for _ in range(count if timed else 50):
                k += 1
                msg.header.stamp.nanosec = k
                t0 = time.monotonic_ns()
                pub.publish(msg)
                limit = t0 + 1_000_000_000
                while (not got or got[-1] != k) and time.monotonic_ns() < limit:
                    waiter.wait(100_000_000)
                if timed and got and got[-1] == k:
                    out.append((time.monotonic_ns() - t0) * 1e-3)
    finally:
        hold_wakeup_latency(-1)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        echo.send_signal(2)
        try:
            echo.wait(10)
        except subprocess.TimeoutExpired:
            echo.kill()
            echo.wait(5)
        log.close()
    return np.array(out)


if __name__ == "__main__":
    sys.exit(echo_main())
