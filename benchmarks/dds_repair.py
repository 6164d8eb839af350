"""How long a reader that fell behind waits for what Fast DDS held back, by heartbeat period.

``python -m benchmarks.dds_repair [--tries N] [--depth D] [--domain-id ID]``: a publisher process
sends 3000 JointStates at 1 kHz (reliable, transient local, keep-last ``--depth``); a subscriber
process (depth 10000) is stopped with SIGSTOP from about the 1600th message until 0.1 s after
the last one, then continued. Printed per try: messages received, which were lost for good,
and how long after the SIGCONT the subscriber had all it would get. Each try runs twice: with
Fast DDS's default heartbeat (3 s) and with the package's profile
(`msg_tools.dds.PROFILE_FILE`, heartbeat 100 ms). Numbers of this machine are in the README
(Reliability). Everything runs on the loopback, in its own ROS domain.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from msg_tools.dds import PROFILE_FILE, PROFILE_VARIABLE

COUNT = 3000
STOP_AT = 1600  # the message the subscriber is stopped near
#: Fast DDS's own default heartbeat (3 s), spelled out: a file without any profile makes Fast
#: DDS log an error.
DEFAULTS_PROFILE = PROFILE_FILE.read_text().replace(
    "<sec>0</sec>\n          <nanosec>100000000</nanosec>",
    "<sec>3</sec>\n          <nanosec>0</nanosec>")


def _qos(depth: int):  # noqa: ANN202 - rclpy is imported in the child processes only
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def publisher(depth: int) -> int:
    """Wait for the subscriber, send ``COUNT`` messages at 1 kHz, print ``done``, linger 5 s."""
    import rclpy
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node("dds_repair_pub")
    pub = node.create_publisher(JointState, "/bench/repair", _qos(depth))
    while pub.get_subscription_count() < 1:
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)
    msg = JointState(name=["a"], position=[0.0])
    t0 = time.monotonic()
    for k in range(COUNT):
        msg.header.stamp.sec = k
        pub.publish(msg)
        if k == STOP_AT:
            print("stop", flush=True)
        while time.monotonic() < t0 + (k + 1) * 1e-3:
            pass
    print("done", flush=True)
    time.sleep(5.0)
    return 0


def subscriber() -> int:
    """Take messages until all arrived or 15 s after the last new one; print what it got."""
    import rclpy
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node("dds_repair_sub")
    got: dict[int, float] = {}
    node.create_subscription(
        JointState, "/bench/repair", lambda m: got.setdefault(m.header.stamp.sec, time.monotonic()),
        _qos(10000))
    last_new, seen = time.monotonic(), 0
    while len(got) < COUNT and time.monotonic() - last_new < 15.0:
        rclpy.spin_once(node, timeout_sec=0.01)
        if len(got) != seen:
            seen, last_new = len(got), time.monotonic()
    lost = sorted(set(range(COUNT)) - set(got))
    print(f"got {len(got)} lost {lost[:5]} complete_at {max(got.values()):.6f}", flush=True)
    return 0


def one_try(profile: Path, depth: int, domain_id: int) -> dict:
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
           "ROS_DOMAIN_ID": str(domain_id), PROFILE_VARIABLE: str(profile)}
    me = [sys.executable, "-m", "benchmarks.dds_repair"]
    sub = subprocess.Popen([*me, "--role", "sub"], env=env, stdout=subprocess.PIPE, text=True)
    pub = subprocess.Popen([*me, "--role", "pub", "--depth", str(depth)], env=env,
                           stdout=subprocess.PIPE, text=True)
    try:
        assert pub.stdout is not None and sub.stdout is not None
        first = pub.stdout.readline().strip()
        if first != "stop":
            raise RuntimeError(f"the publisher did not start: {first!r}, exit {pub.poll()}")
        sub.send_signal(signal.SIGSTOP)
        if pub.stdout.readline().strip() != "done":
            raise RuntimeError("the publisher did not finish")
        time.sleep(0.1)
        resumed = time.monotonic()
        sub.send_signal(signal.SIGCONT)
        line = sub.stdout.readline().split()
    finally:
        for proc in (pub, sub):
            proc.send_signal(signal.SIGCONT)
            proc.kill()
            proc.wait()
    got, complete_at = int(line[1]), float(line[-1])
    lost = " ".join(line[3:-2]).strip("[]")
    return {"got": got, "lost": lost, "after_resume_s": round(complete_at - resumed, 3)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.dds_repair",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--role", choices=("pub", "sub"), help=argparse.SUPPRESS)
    parser.add_argument("--depth", type=int, default=5000, help="publisher history (5000)")
    parser.add_argument("--tries", type=int, default=3)
    parser.add_argument("--domain-id", type=int, default=96)
    args = parser.parse_args(argv)
    if args.role == "pub":
        return publisher(args.depth)
    if args.role == "sub":
        return subscriber()
    with tempfile.TemporaryDirectory() as tmp:
        empty = Path(tmp) / "defaults.xml"
        empty.write_text(DEFAULTS_PROFILE)
        assert DEFAULTS_PROFILE != PROFILE_FILE.read_text()
        for k in range(args.tries):
            for name, profile in (("Fast DDS defaults", empty), ("package profile", PROFILE_FILE)):
                r = one_try(profile, args.depth, args.domain_id)
                print(f"try {k + 1}, {name:17s}: {r['got']}/{COUNT} received, lost "
                      f"{r['lost'] or 'none'}, complete {r['after_resume_s']:.3f} s after SIGCONT",
                      flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
