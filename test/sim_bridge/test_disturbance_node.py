"""apc_disturbance with apc_sim as real processes: service pushes, the paper's schedule, refusals.

The controller is the PD + gravity `LockstepClient` of test_sim_node (the lockstep loop needs an
answer to every state; the leg stands under 2 N pushes with it).
"""

from __future__ import annotations

import re
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_process import NodeProcess, TopicProbe, console_script, held_by_step
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger
from test_sim_node import (
    MS,
    TIMEOUT_SCALE,
    LockstepClient,
    ros_args,
    run_steps,
    sim_process,
    wait_for_topics,
)

from msg_tools.conversions import stamp_to_ns
from msg_tools.paths import share_file
from sim_bridge.push import PushRequest, accepted_to_json, push_request_from_json

pytestmark = pytest.mark.ros

PAPER = {  # link -> (force, [start_step, end_step) windows): config/disturbance.yaml
    "trunk": ((2.0, 0.0, 0.0), [(2500, 2625), (5500, 5625)]),
    "waist": ((0.0, 2.0, 0.0), [(8500, 8625)]),
}


@contextmanager
def disturbance_process(ros_env: dict[str, str], log_dir: Path, *args: str, **params: Any):
    """apc_disturbance as a NodeProcess (extra ``args`` go after ``--ros-args``)."""
    cmd = [console_script("apc_disturbance"), *ros_args(**params), *args]
    proc = NodeProcess(cmd, ros_env, log_dir, "disturbance")
    try:
        yield proc
    finally:
        proc.stop()


def push_changes(probe: TopicProbe) -> dict[int, tuple[str, tuple[float, float, float]]]:
    """/sim/applied_wrench (published on change) as {step of a change: (frame_id, force)}."""
    out = {}
    for m in probe.messages["/sim/applied_wrench"]:
        f = m.wrench.force
        out[stamp_to_ns(m.header.stamp) // MS] = (m.header.frame_id, (f.x, f.y, f.z))
    return out


def applied_by_step(probe: TopicProbe, last: int) -> dict[int, tuple[str, Any]]:
    """The push on each step 0..last: {step: (frame_id, force)}."""
    return held_by_step(push_changes(probe).items(), last)


def zmp_by_step(probe: TopicProbe) -> dict[int, np.ndarray]:
    """Measured ZMP [m] in the sole frame from /foot/wrench: (-my/fz, mx/fz)."""
    out = {}
    for m in probe.messages["/foot/wrench"]:
        w = m.wrench
        if w.force.z > 0.0:
            out[stamp_to_ns(m.header.stamp) // MS] = np.array(
                [-w.torque.y / w.force.z, w.torque.x / w.force.z]
            )
    return out


def windows(applied: dict[int, tuple[str, Any]], link: str) -> list[tuple[int, int]]:
    """Maximal runs of consecutive steps on which ``link`` is pushed, as [start, end)."""
    steps = sorted(k for k, (frame, _) in applied.items() if link in frame.split(","))
    runs: list[tuple[int, int]] = []
    for k in steps:
        if runs and runs[-1][1] == k:
            runs[-1] = (runs[-1][0], k + 1)
        else:
            runs.append((k, k + 1))
    return runs


def call(client: LockstepClient, service: str) -> Trigger.Response:
    response = client.probe.call(Trigger, service, Trigger.Request())
    assert response is not None, f"no answer from {service}"
    return response


def wait_until_it_sees_the_sim(client: LockstepClient, dist: NodeProcess) -> None:
    """Step the sim until the disturbance node's /diagnostics says a simulator is running.

    Until its /clock reader and /sim/push writer have matched the sim, the node refuses a push
    ("no simulator running: no /clock received yet"), as documented; how long discovery takes
    is the machine's (on a loaded CI host it outlasted 100 lockstep steps and eight parameter
    calls), so a test that pushes waits for the node's own word, as a user would.
    """
    status = client.wait_diagnostics(
        lambda d: d["sim_running"] == "true", 10.0, name="disturbance: pushes")
    assert status is not None, (
        f"{client.diagnostics('disturbance: pushes')[-1:]}\n{dist.output()}")


def test_service_push_is_applied_on_the_announced_steps_and_moves_the_zmp(
    ros_env, domain_id, tmp_path
):
    with (
        TopicProbe(domain_id) as probe,
        sim_process(ros_env, tmp_path, command_timeout=5.0) as sim,
        disturbance_process(ros_env, tmp_path) as dist,
    ):
        client = LockstepClient(probe)
        run_steps(client, sim, 300, 15.0)
        wait_until_it_sees_the_sim(client, dist)
        results = client.set_parameters(
            "disturbance", **{"push.force": [2.0, 0.0, 0.0], "push.delay": 0.1}
        )
        assert all(r.successful for r in results), results
        response = call(client, "/disturbance/push")
        assert response.success, f"{response.message}\n{dist.output()}"
        start, end = map(int, re.search(r"steps \[(\d+), (\d+)\)", response.message).groups())
        assert end - start == 125
        assert "'trunk'" in response.message and "[2.0, 0.0, 0.0] N" in response.message
        run_steps(client, sim, end + 50, 10.0)
        wait_for_topics(client, ("/foot/wrench",), end + 50)
        wait_for_topics(client, ("/sim/applied_wrench",), end)  # the push's last change

        # On change: with state 0, on the push's first step and on the step after its last.
        assert sorted(push_changes(probe)) == [0, start, end]
        applied = applied_by_step(probe, end + 50)
        assert windows(applied, "trunk") == [(start, end)]
        assert all(applied[k] == ("trunk", (2.0, 0.0, 0.0)) for k in range(start, end))
        assert applied[start - 1] == ("world", (0.0, 0.0, 0.0))
        assert applied[end] == ("world", (0.0, 0.0, 0.0))
        zmp = zmp_by_step(probe)
        before = np.mean([zmp[k] for k in range(start - 50, start)], axis=0)
        during = np.mean([zmp[k] for k in range(start + 1, end + 1)], axis=0)
        assert during[0] - before[0] > 0.005, f"ZMP x {before[0]:.4f} -> {during[0]:.4f} m"
        assert abs(during[1] - before[1]) < 0.002
        assert sim.alive() and dist.alive()


def test_paper_schedule_fires_three_pushes_at_the_paper_times(ros_env, domain_id, tmp_path):
    paper = share_file("config/disturbance.yaml")
    with (
        TopicProbe(domain_id) as probe,
        sim_process(ros_env, tmp_path, command_timeout=5.0, start_paused=True) as sim,
        disturbance_process(ros_env, tmp_path, "--params-file", str(paper)) as dist,
    ):
        client = LockstepClient(probe)
        assert client.spin_until(
            lambda: "sent 3 of 3 scheduled pushes" in dist.output(), 15.0 * TIMEOUT_SCALE
        ), (
            dist.output()
        )
        response = probe.call(SetBool, "/sim/set_pause", SetBool.Request(data=False))
        assert response is not None and response.success
        run_steps(client, sim, 8700, 19.0)
        wait_for_topics(client, ("/foot/wrench",), 8700)
        last_change = max(e0 for _, windows_ in PAPER.values() for _, e0 in windows_)
        wait_for_topics(client, ("/sim/applied_wrench",), last_change - 1)

        applied = applied_by_step(probe, 8700)
        for link, (force, expected) in PAPER.items():
            got = windows(applied, link)
            assert len(got) == len(expected), f"{link}: {got}"
            for (s, e), (s0, e0) in zip(got, expected, strict=True):
                assert abs(s - s0) <= 1 and abs(e - e0) <= 1, f"{link}: {got} != {expected}"
                assert all(applied[k][1] == force for k in range(s, e))
        # The waist push (+y) moves the measured ZMP towards +y.
        zmp = zmp_by_step(probe)
        before = np.mean([zmp[k] for k in range(8450, 8500)], axis=0)
        during = np.mean([zmp[k] for k in range(8501, 8626)], axis=0)
        assert during[1] - before[1] > 0.005, f"ZMP y {before[1]:.4f} -> {during[1]:.4f} m"
        assert sim.alive() and dist.alive()


def test_bad_requests_are_refused_with_a_reason_and_change_nothing(ros_env, domain_id, tmp_path):
    with (
        TopicProbe(domain_id) as probe,
        sim_process(ros_env, tmp_path, command_timeout=5.0) as sim,
        disturbance_process(ros_env, tmp_path, sim_timeout=0.5) as dist,
    ):
        client = LockstepClient(probe)
        run_steps(client, sim, 100, 15.0)
        wait_until_it_sees_the_sim(client, dist)
        refusals = {
            "unknown link": ({"push.link": "nose"}, "valid links: foot"),
            "non-finite force": ({"push.force": [float("nan"), 0.0, 0.0]}, "finite"),
            "infinite force": ({"push.force": [0.0, float("inf"), 0.0]}, "finite"),
            "over-limit force": ({"push.force": [0.0, 0.0, 11.0]}, "exceeds max_force=10"),
            "short force": ({"push.force": [1.0, 0.0]}, "3 components"),
            "zero duration": ({"push.duration": 0.0}, "push.duration"),
            "negative duration": ({"push.duration": -0.1}, "push.duration"),
            "start in the past": ({"push.delay": -0.5}, "push.delay"),
        }
        for what, (values, reason) in refusals.items():
            results = client.set_parameters("disturbance", **values)
            assert not results[0].successful, what
            assert reason in results[0].reason, f"{what}: {results[0].reason}"
        # Nothing changed: the defaults push 2 N along +x on the trunk.
        first = call(client, "/disturbance/push")
        assert first.success and "'trunk' with [2.0, 0.0, 0.0] N" in first.message, first.message
        overlap = call(client, "/disturbance/push")
        assert not overlap.success and "overlap" in overlap.message, overlap.message
        # Different links superpose.
        assert client.set_parameters("disturbance", **{"push.link": "waist"})[0].successful
        assert call(client, "/disturbance/push").success
        cancel = call(client, "/disturbance/cancel")
        assert cancel.success and "cancel sent" in cancel.message
        # After the cancel the trunk is free again.
        assert client.set_parameters("disturbance", **{"push.link": "trunk"})[0].successful
        client.spin_until(lambda: False, 0.05)
        again = call(client, "/disturbance/push")
        assert again.success, again.message
        k = client.latest_step()
        run_steps(client, sim, k + 20, 5.0)
        assert sim.alive() and dist.alive()

        # No simulator running: refused, and the node keeps running.
        sim.stop()
        client.spin_until(lambda: False, 0.7)
        gone = call(client, "/disturbance/push")
        assert not gone.success and "no simulator running" in gone.message, gone.message
        assert not call(client, "/disturbance/cancel").success
        status = client.wait_diagnostics(
            lambda d: d["sim_running"] == "false" and int(d["requests_refused"]) == 3,
            3.0,
            name="disturbance: pushes",
        )
        assert status is not None, client.diagnostics("disturbance: pushes")[-1:]
        assert status["level"] == 1 and "no simulator running" in status["message"]
        assert dist.alive()


def test_invalid_schedules_stop_the_node_with_the_reason(ros_env, tmp_path):
    cases = {
        "unknown_link": (
            [
                "-p",
                "schedule.a.link:=nose",
                "-p",
                "schedule.a.force:=[1.0, 0.0, 0.0]",
                "-p",
                "schedule.a.start:=1.0",
            ],
            "schedule.a: unknown link 'nose'",
        ),
        "overlap": (
            [
                "-p",
                "schedule.a.link:=trunk",
                "-p",
                "schedule.a.force:=[1.0, 0.0, 0.0]",
                "-p",
                "schedule.a.start:=1.0",
                "-p",
                "schedule.b.link:=trunk",
                "-p",
                "schedule.b.force:=[1.0, 0.0, 0.0]",
                "-p",
                "schedule.b.start:=1.1",
            ],
            "schedule.b: overlaps the push on 'trunk'",
        ),
        "over_limit": (
            [
                "-p",
                "schedule.a.link:=trunk",
                "-p",
                "schedule.a.force:=[100.0, 0.0, 0.0]",
                "-p",
                "schedule.a.start:=1.0",
            ],
            "exceeds max_force",
        ),
        "missing": (["-p", "schedule.a.link:=trunk"], "schedule.a: missing force, start"),
    }
    procs = {}
    for key, (args, _) in cases.items():
        names = "[a, b]" if key == "overlap" else "[a]"
        cmd = [
            console_script("apc_disturbance"),
            "--ros-args",
            "-p",
            f"schedule.names:={names}",
            *args,
        ]
        procs[key] = NodeProcess(cmd, ros_env, tmp_path, key)
    for key, (_, reason) in cases.items():
        procs[key].assert_refused(reason)


def test_requests_are_sent_again_until_the_simulator_acknowledges_them(
    ros_env, domain_id, tmp_path
):
    """A request lost at a late match (the simulator's reader not yet matched, whatever the
    writer's side says) must still arrive: the node repeats each push until its id is listed on
    /sim/accepted_pushes, then stops. The test plays a paused simulator that acknowledges late."""
    paper = share_file("config/disturbance.yaml")
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    with (
        TopicProbe(domain_id, "fake_sim") as probe,
        disturbance_process(ros_env, tmp_path, "--params-file", str(paper)) as dist,
    ):
        node = probe.node
        received: list[PushRequest] = []
        node.create_subscription(
            String, "/sim/push", lambda m: received.append(push_request_from_json(m.data)),
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        clock = node.create_publisher(Clock, "/clock", 10)
        acks = node.create_publisher(String, "/sim/accepted_pushes", latched)
        node.create_timer(0.05, lambda: clock.publish(Clock()))  # a sim paused at t = 0

        def copies() -> dict[int, int]:
            out: dict[int, int] = {}
            for r in received:
                out[r.id] = out.get(r.id, 0) + 1
            return out

        assert probe.spin_until(
            lambda: len(copies()) == 3 and min(copies().values()) >= 3, 15.0 * TIMEOUT_SCALE
        ), (copies(), dist.output())
        by_id = {r.id: r.push for r in received}
        assert sorted(p.start for p in by_id.values()) == [2.5, 5.5, 8.5]
        acks.publish(String(data=accepted_to_json(
            [(i, p.start_step(0.001)) for i, p in sorted(by_id.items())])))
        probe.spin_until(lambda: False, 0.5)  # a re-send already in flight may still come
        settled = len(received)
        probe.spin_until(lambda: False, 1.0)
        assert len(received) == settled, copies()
        assert dist.alive()


def test_a_push_now_acknowledged_after_its_start_is_not_reported_lost(ros_env, domain_id, tmp_path):
    """In realtime a "push now" starts one step after it is sent, before its acknowledgement can
    come back; one acknowledged 0.15 s later was applied and must not WARN, one never
    acknowledged must (once, and only that one). The test plays a running simulator."""
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    with (
        TopicProbe(domain_id, "fake_sim") as probe,
        disturbance_process(ros_env, tmp_path) as dist,
    ):
        node = probe.node
        received: list[PushRequest] = []
        acked: list[PushRequest] = []
        acks = node.create_publisher(String, "/sim/accepted_pushes", latched)

        def acknowledge(request: PushRequest) -> None:
            acked.append(request)
            acks.publish(String(data=accepted_to_json(
                [(r.id, r.push.start_step(0.001)) for r in acked])))

        def on_push(msg: String) -> None:
            request = push_request_from_json(msg.data)
            if request.id in {r.id for r in received}:
                return  # a re-send
            received.append(request)
            if len(received) == 1:  # the first one acknowledged late, the second never
                timer = node.create_timer(0.15, lambda: (acknowledge(request), timer.cancel()))

        node.create_subscription(String, "/sim/push", on_push,
                                 QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        clock = node.create_publisher(Clock, "/clock", 10)
        sim_ns = [0]

        def tick() -> None:  # a simulator running in real time, /clock at 100 Hz
            sim_ns[0] += 10_000_000
            clock.publish(Clock(clock=Time(sec=sim_ns[0] // 10**9, nanosec=sim_ns[0] % 10**9)))

        node.create_timer(0.01, tick)

        def push_now() -> Trigger.Response:
            deadline = time.monotonic() + 20.0 * TIMEOUT_SCALE
            while True:
                response = probe.call(Trigger, "/disturbance/push", Trigger.Request())
                assert response is not None, dist.output()
                if response.success or "no simulator" not in response.message or \
                        time.monotonic() > deadline:  # fmt: skip
                    return response
                probe.spin_until(lambda: False, 0.2)

        first = push_now()
        assert first.success, f"{first.message}\n{dist.output()}"
        assert probe.spin_until(lambda: len(acked) == 1, 5.0 * TIMEOUT_SCALE), dist.output()
        probe.spin_until(lambda: False, 0.5)
        second = push_now()
        assert second.success, f"{second.message}\n{dist.output()}"
        assert probe.spin_until(lambda: "was not acknowledged" in dist.output(),
                                5.0 * TIMEOUT_SCALE), dist.output()  # fmt: skip
        probe.spin_until(lambda: False, 1.0)
        lost = [line for line in dist.output().splitlines() if "was not acknowledged" in line]
        assert len(received) == 2, received
        assert len(lost) == 1 and f"push {received[1].id} " in lost[0], dist.output()
