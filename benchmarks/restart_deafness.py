"""How often a controller SIGKILLed and started again never hears the simulator.

``python -m benchmarks.restart_deafness [--restarts N] [--gap S] [--busy] [--reconnect-after S]
[--domain-id ID]``:
a realtime `apc_sim` and an `apc_controller`; N times, the controller is SIGKILLed, ``--gap``
seconds later a new one is started, and this process (one rclpy node, here from the start)
waits up to 15 s for 200 of its commands on ``/joint_commands``. A restart that gets none is
*deaf*; then a fresh process subscribes to ``/joint_states`` for 4 s and prints what it got (it
hears the sim: the sim's writer works, the restarted participant does not). ``--busy`` keeps one
core busy with another process, as the CI's loaded runs do. Measured here (README, Reliability):
deaf in 2 of 25 and 3 of 30 restarts with one core busy, 0 of 20 quiet; the known Fast DDS 2.14
shared-memory defect after a crashed participant (eProsima/Fast-DDS#5469). Those figures are
with ``--reconnect-after 0``: the controller's cure (`msg_tools.inputs`: inputs taken through a
new participant after ``input_reconnect_after`` [s] of silence from a present publisher) off. By
default the node's own default applies, and each line says whether the restart moved its inputs.
Everything runs on the loopback, in its own ROS domain. With the cure on (2026-12-21, one core
busy): 0 of 30 and 0 of 12 deaf; 4 and 1 restarts moved their inputs (the one whose reason was
printed: its reader matched to the sim's writer, nothing received for 3 s).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from apc_controller.bringup import NODE_MODULES, Child, child_env, start_child
from msg_tools.watcher import Watcher

SIM_PARAMS = ["mode:=realtime", "command_timeout:=0.2", "timeout_torque:=damping"]
WAIT_S = 15.0  # for the restarted controller's first ANSWERS commands [s]
ANSWERS = 200
FRESH_S = 4.0  # how long the fresh subscriber listens [s]


class Counter:
    """A `Watcher` (the package's own node on a private context) counting one topic's messages."""

    def __init__(self, name: str, domain_id: int, topic: str, depth: int) -> None:
        from sensor_msgs.msg import JointState

        self.watcher = Watcher(name, domain_id)
        self.count = 0
        self.watcher.node.create_subscription(JointState, topic, self._on_message, depth)

    def _on_message(self, _: object) -> None:
        self.count += 1

    def spin_until(self, condition: Callable[[], bool], timeout: float) -> bool:
        """Serve callbacks until ``condition()`` or ``timeout`` [s]; returns the condition."""
        end = time.monotonic() + timeout
        while time.monotonic() < end and not condition():
            self.watcher.spin(0.02, period=0.02)
        return condition()


def fresh_subscriber(domain_id: int) -> int:
    """Print how many /joint_states a brand-new participant gets in `FRESH_S`."""
    counter = Counter("restart_deafness_fresh", domain_id, "/joint_states", 10)
    counter.spin_until(lambda: False, FRESH_S)
    print(counter.count, flush=True)
    counter.watcher.close()
    return 0


def _node(name: str, params: list[str]) -> list[str]:
    args = [sys.executable, "-m", NODE_MODULES[name], "--ros-args"]
    for p in params:
        args += ["-p", p]
    return args


def measure(restarts: int, gap: float, domain_id: int, log_dir: Path,
            reconnect_after: float | None = None,
            report: Callable[[str], None] = print) -> tuple[int, int]:
    """Run the restarts; returns how many were deaf and how many moved their inputs."""
    env = child_env(domain_id, log_dir / "ros_log")
    sim = start_child("sim", _node("sim", SIM_PARAMS), env, log_dir)
    ctrl_params = ["use_sim_time:=true"]
    if reconnect_after is not None:
        ctrl_params.append(f"input_reconnect_after:={float(reconnect_after)}")
    ctrl_cmd = _node("controller", ctrl_params)
    ctrl: Child = start_child("controller0", ctrl_cmd, env, log_dir)
    commands = Counter("restart_deafness", domain_id, "/joint_commands", 1000)
    spin_until = commands.spin_until

    deaf = moved = 0
    try:
        if not spin_until(lambda: commands.count >= ANSWERS, 60.0):
            raise RuntimeError(f"the first controller never answered:\n{ctrl.output()[-2000:]}")
        for k in range(1, restarts + 1):
            ctrl.proc.send_signal(signal.SIGKILL)
            ctrl.proc.wait()
            spin_until(lambda: False, gap)
            before = commands.count
            started = time.monotonic()
            ctrl = start_child(f"controller{k}", ctrl_cmd, env, log_dir)
            heard = spin_until(lambda n=before: commands.count - n >= ANSWERS, WAIT_S)
            line = f"restart {k}: {'answers' if heard else 'DEAF'} after " \
                   f"{time.monotonic() - started:.1f} s"
            why = [x for x in ctrl.output().splitlines() if "new DDS participant" in x]
            if why:
                moved += 1
                silence = why[0].partition("nothing received ")[2].partition(":")[0]
                line += f" (its inputs moved: nothing {silence})"
            if not heard:
                deaf += 1
                fresh = subprocess.run(
                    [sys.executable, "-m", "benchmarks.restart_deafness", "--role", "fresh",
                     "--domain-id", str(domain_id)],
                    env=env, capture_output=True, text=True, timeout=60)
                line += f"; a fresh process got {fresh.stdout.strip() or '?'} states in " \
                        f"{FRESH_S:.0f} s"
            report(line)
    finally:
        for child in (ctrl, sim):
            child.proc.send_signal(signal.SIGINT)
            try:
                child.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                child.proc.kill()
                child.proc.wait()
        commands.watcher.close()
    return deaf, moved


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.restart_deafness",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--role", choices=("fresh",), help=argparse.SUPPRESS)
    parser.add_argument("--restarts", type=int, default=30)
    parser.add_argument("--gap", type=float, default=2.5,
                        help="seconds between the SIGKILL and the restart (2.5)")
    parser.add_argument("--busy", action="store_true", help="keep one core busy meanwhile")
    parser.add_argument("--reconnect-after", type=float, default=None, metavar="S",
                        help="the controller's input_reconnect_after [s] (0: the cure off; "
                        "default: the node's default)")
    parser.add_argument("--domain-id", type=int, default=97)
    args = parser.parse_args(argv)
    if not 1 <= args.domain_id <= 101:
        parser.error(f"--domain-id {args.domain_id} must be in [1, 101]")
    # This process is a participant too (its `Watcher`, on --domain-id): localhost only.
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if args.role == "fresh":  # started by `measure` with the children's environment
        return fresh_subscriber(args.domain_id)
    if args.restarts < 1:
        parser.error(f"--restarts {args.restarts} must be at least 1")
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.busy else None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            deaf, moved = measure(args.restarts, args.gap, args.domain_id, Path(tmp),
                                  args.reconnect_after)
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    cure = "default" if args.reconnect_after is None else f"{args.reconnect_after} s"
    print(f"{deaf} of {args.restarts} restarts deaf, {moved} moved their inputs "
          f"({'one core busy' if args.busy else 'quiet'}, restart {args.gap} s after the kill, "
          f"input_reconnect_after {cure})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
