"""apc_sim as a real process on a private domain: stamps, lockstep, bad input, determinism.

A `LockstepClient` in the test process plays the controller: it answers every new state on
/joint_states with a PD + gravity command (Pinocchio, fixed foot) stamped with the state's stamp,
or with whatever its ``answer`` function returns. It spins through the node's own
`SubscriptionWaiter` (much cheaper than an executor turn), so the pair runs at several hundred
steps per second on two shared cores. The other sim_bridge node tests import it from here.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_process import (
    NodeProcess,
    TopicProbe,
    console_script,
    cpu_latency_in_force,
    held_by_step,
)
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from msg_tools.conversions import stamp_to_ns
from msg_tools.paths import default_urdf, share_file
from msg_tools.waiter import SubscriptionWaiter
from sim_bridge.push import Push, accepted_from_json, push_to_json
from sim_bridge.sim_settings import paused_stamp_ns

pytestmark = pytest.mark.ros

JOINTS = ["ankle_roll", "ankle_pitch", "knee", "hip_pitch", "hip_roll"]
Q0 = np.array([0.0, 0.2, -0.4, 0.2, 0.0])
MS = 1_000_000

Answer = Callable[[int, np.ndarray, np.ndarray], Any]


class PdGravity:
    """``tau = kp (q0 - q) - kd v + g(q)`` [N·m]: enough to keep the leg standing."""

    def __init__(self, kp: float = 20.0, kd: float = 0.5) -> None:
        import pinocchio as pin

        self._pin = pin
        self.model = pin.buildModelFromUrdf(str(default_urdf()))
        self.data = self.model.createData()
        self.kp, self.kd = kp, kd

    def __call__(self, stamp_ns: int, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        g = self._pin.computeGeneralizedGravity(self.model, self.data, q)
        return self.kp * (Q0 - q) - self.kd * v + g


#: The sim's per-step topics besides /joint_states, each stamped with its state's time
#: (/foot/ankle_wrench with publish_ankle_wrench only). /sim/applied_wrench is on change.
STAMPED_TOPICS = ("/foot/wrench", "/foot/ankle_wrench", "/sim/foot_pose")

# Wall-clock budgets are generous: these tests assert what happens, not how fast (that is
# `make bench`); a loaded 2-core machine may run the loop several times slower than usual.
TIMEOUT_SCALE = float(os.environ.get("APC_TEST_TIMEOUT_SCALE", "6"))


class LockstepClient:
    """Plays the controller: answers each new /joint_states stamp once, records topics.

    Args:
        probe: the TopicProbe whose node and context are used.
        answer: ``(stamp [ns], q, v) -> tau`` array (sent as a JointState command), a message
            (JointState or Float64MultiArray, sent as it is), or None (no answer).
    """

    def __init__(self, probe: TopicProbe, answer: Answer | None = None) -> None:
        self.probe = probe
        self.node = probe.node
        self.answer = answer if answer is not None else PdGravity()
        self.hold = False  # True: record states but do not answer
        self.states: list[JointState] = []
        self.answered: list[int] = []  #: stamps answered, in order (each once)
        self._sent: dict[int, Any] = {}
        self.pub = self.node.create_publisher(JointState, "/joint_commands", 100)
        self.pub_array = self.node.create_publisher(
            Float64MultiArray, "/effort_controller/commands", 100
        )
        self.pub_push = self.node.create_publisher(String, "/sim/push", 100)
        self.node.create_subscription(JointState, "/joint_states", self._on_state, 1000)
        probe.subscribe("/diagnostics", DiagnosticArray)
        # Read as the sim offers them (transient local, 1000 deep), as a recorder does: each
        # topic matches on its own, and one that matches after this client's first answer
        # (the sim stops re-sending state 0 once it steps) is still served state 0. /clock
        # too: read volatile, its reader once matched after state 0's last send, and the
        # probe had no /clock of step 0 (a fresh-clone run of 2026-12-21, one in ten).
        durable = QoSProfile(
            depth=1000,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        for topic, msg_type in (
            ("/clock", Clock),
            ("/foot/wrench", WrenchStamped),
            ("/foot/ankle_wrench", WrenchStamped),
            ("/sim/foot_pose", PoseStamped),
            ("/sim/applied_wrench", WrenchStamped),
        ):
            probe.subscribe(topic, msg_type, durable)
        latched = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        probe.subscribe("/robot_description", String, latched)

    def _on_state(self, msg: JointState) -> None:
        """Answer every state message; a repeated stamp gets the same command again (the sim
        repeats state 0 until a first command gets through discovery)."""
        self.states.append(msg)
        if self.hold:
            return
        stamp = stamp_to_ns(msg.header.stamp)
        out = self._sent.get(stamp)
        if out is None:
            out = self.answer(stamp, np.asarray(msg.position), np.asarray(msg.velocity))
            if out is None:
                return
            if not isinstance(out, (JointState, Float64MultiArray)):
                cmd = JointState(name=JOINTS, effort=[float(x) for x in out])
                cmd.header.stamp = msg.header.stamp
                out = cmd
            self._sent[stamp] = out
            self.answered.append(stamp)
        if isinstance(out, Float64MultiArray):
            self.pub_array.publish(out)
        else:
            self.pub.publish(out)

    def spin_until(self, condition: Callable[[], bool], timeout: float) -> bool:
        """Serve subscriptions until ``condition()`` or ``timeout`` [s] of wall time."""
        import time

        waiter = SubscriptionWaiter(self.probe.context, list(self.node.subscriptions))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            waiter.wait(10 * MS)
        return condition()

    def state_stamps(self) -> list[int]:
        """Distinct /joint_states stamps in arrival order (repeats before the first command
        dropped)."""
        seen: set[int] = set()
        out = []
        for msg in self.states:
            s = stamp_to_ns(msg.header.stamp)
            if s not in seen:
                seen.add(s)
                out.append(s)
        return out

    def latest_step(self) -> int:
        """Step index of the newest state received (-1 before any)."""
        return stamp_to_ns(self.states[-1].header.stamp) // MS if self.states else -1

    def push(self, request: dict[str, Any] | str) -> None:
        """Send a /sim/push request (a dict is JSON-encoded) once the sim subscribes."""
        assert self.spin_until(lambda: self.pub_push.get_subscription_count() > 0, 10.0)
        data = request if isinstance(request, str) else json.dumps(request)
        self.pub_push.publish(String(data=data))

    def diagnostics(self, name: str = "sim: simulator") -> list[dict[str, str]]:
        """Every diagnostics status named ``name`` received so far, as dicts (+ level, message)."""
        out = []
        for array in self.probe.messages["/diagnostics"]:
            for status in array.status:
                if status.name == name:
                    values = {kv.key: kv.value for kv in status.values}
                    values["level"] = int.from_bytes(status.level, "little")
                    values["message"] = status.message
                    out.append(values)
        return out

    def wait_diagnostics(
        self,
        predicate: Callable[[dict[str, str]], bool],
        timeout: float,
        name: str = "sim: simulator",
    ) -> dict[str, str] | None:
        """The first status named ``name`` that satisfies ``predicate`` (None on timeout)."""
        found: list[dict[str, str]] = []

        def check() -> bool:
            found[:] = [d for d in self.diagnostics(name) if predicate(d)]
            return bool(found)

        self.spin_until(check, timeout * TIMEOUT_SCALE)
        return found[0] if found else None

    def set_parameters(self, node: str, **values: Any) -> list[Any]:
        """SetParameters on ``/<node>/set_parameters``; returns the results (reasons inside)."""
        request = SetParameters.Request()
        request.parameters = [
            ParameterMsg(name=k, value=parameter_value(v)) for k, v in values.items()
        ]
        response = self.probe.call(SetParameters, f"/{node}/set_parameters", request)
        assert response is not None, f"no /{node}/set_parameters service"
        return list(response.results)


def parameter_value(value: Any) -> ParameterValue:
    """A Python value as a rcl_interfaces ParameterValue."""
    if isinstance(value, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    if isinstance(value, int):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    if isinstance(value, float):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    if isinstance(value, str):
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    if all(isinstance(x, str) for x in value):
        return ParameterValue(type=ParameterType.PARAMETER_STRING_ARRAY, string_array_value=value)
    return ParameterValue(
        type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[float(x) for x in value]
    )


def ros_args(**params: Any) -> list[str]:
    """``--ros-args -p name:=value ...`` for a console script."""
    args = ["--ros-args"]
    for name, value in params.items():
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, (list, tuple)):
            text = "[" + ", ".join(str(x) for x in value) + "]"
        else:
            text = str(value)
        args += ["-p", f"{name}:={text}"]
    return args


@contextmanager
def sim_process(
    ros_env: dict[str, str],
    log_dir: Path,
    name: str = "sim",
    params_file: Path | None = None,
    **params: Any,
):
    """apc_sim with ``params`` (after ``params_file``) as a NodeProcess, stopped on exit."""
    cmd = [console_script("apc_sim"), *ros_args(**params)]
    if params_file is not None:
        cmd[2:2] = ["--params-file", str(params_file)]
    proc = NodeProcess(cmd, ros_env, log_dir, name)
    try:
        yield proc
    finally:
        proc.stop()


def run_steps(client: LockstepClient, sim: NodeProcess, steps: int, timeout: float) -> None:
    """Spin until the client has seen state ``steps`` (fails with the sim's log otherwise)."""
    ok = client.spin_until(lambda: client.latest_step() >= steps, timeout * TIMEOUT_SCALE)
    assert ok, f"reached step {client.latest_step()} of {steps}\n{sim.output()}"


def wait_for_topics(client: LockstepClient, topics: tuple[str, ...], step: int,
                    timeout: float = 10.0) -> None:
    """Spin until each of the sim's stamped ``topics`` has reached state ``step`` at the probe.

    They are published with /joint_states but delivered on their own: a reader starved of CPU
    can lose a sample in the shared-memory transport and get it, and every later one, only
    when the writer's next heartbeat repairs it (100 ms with the package's Fast DDS profile),
    while /joint_states has gone on. Reliable delivery is in order, so a topic's newest stamp
    at ``step`` or later means it holds every step before.
    """
    probe = client.probe

    def newest(topic: str) -> int:
        msgs = probe.messages[topic]
        return stamp_to_ns(msgs[-1].header.stamp) // MS if msgs else -1

    ok = client.spin_until(lambda: all(newest(t) >= step for t in topics),
                           timeout * TIMEOUT_SCALE)  # fmt: skip
    assert ok, f"the probe's topics stop short of step {step}: " + ", ".join(
        f"{t} at {newest(t)}" for t in topics)


# -- tests --------------------------------------------------------------------------------------


def test_stamps_match_and_lockstep_gives_one_step_per_command(ros_env, domain_id, tmp_path):
    sim_yaml = share_file("config/sim.yaml")  # the paper's settings, as a params file
    with (
        TopicProbe(domain_id) as probe,
        sim_process(ros_env, tmp_path, params_file=sim_yaml, command_timeout=5.0,
                    publish_ankle_wrench=True) as sim,
    ):
        client = LockstepClient(probe)
        run_steps(client, sim, 300, 15.0)

        # The sim waits: no answer, no step (for 0.3 s, well below command_timeout).
        client.hold = True
        client.spin_until(lambda: False, 0.3)
        held = client.latest_step()
        assert held == len(client.answered), "a step was taken without a command"
        client.spin_until(lambda: False, 0.3)
        assert client.latest_step() == held
        client.hold = False
        # Answering the held state again restarts the loop.
        client._on_state(client.states[-1])
        run_steps(client, sim, held + 50, 5.0)
        client.hold = True
        # The state that the last command stepped to, then its other topics.
        last = client.answered[-1] // MS + 1
        assert client.spin_until(lambda: client.latest_step() >= last, 10.0 * TIMEOUT_SCALE)
        wait_for_topics(client, STAMPED_TOPICS, last)

        stamps = client.state_stamps()
        assert stamps[0] == 0
        assert np.all(np.diff(stamps) == MS), "joint states are not 1 ms apart"
        # Exactly one step per command: state k + 1 exists iff the command for state k was sent.
        assert len(stamps) == len(client.answered) + 1
        assert client.answered == stamps[:-1]
        for topic in STAMPED_TOPICS:
            msgs = probe.messages[topic]
            got = [stamp_to_ns(m.header.stamp) for m in msgs]
            assert sorted(set(got)) == stamps, f"{topic} stamps differ from /joint_states"
        # /clock at the default 100 Hz: every 10th step, and the step the sim waits on (re-sent
        # every 0.1 s, so that use_sim_time nodes see where it stands): the two holds here, and
        # any state this client took more than 0.1 s to answer, which depends on the machine
        # (three such, once). Far from every step, in any case.
        clocks = {stamp_to_ns(m.clock) for m in probe.messages["/clock"]}
        assert {s for s in stamps if s % (10 * MS) == 0} <= clocks <= set(stamps)
        assert len(clocks) <= len(stamps) // 5, "not decimated"
        assert {m.header.frame_id for m in probe.messages["/foot/wrench"]} == {"sole"}
        assert {m.header.frame_id for m in probe.messages["/foot/ankle_wrench"]} == {"ankle_link"}
        assert {m.header.frame_id for m in probe.messages["/sim/foot_pose"]} == {"world"}
        # No push: the applied wrench is published once, with state 0 (its re-sends included).
        pushes = probe.messages["/sim/applied_wrench"]
        assert {stamp_to_ns(m.header.stamp) for m in pushes} == {0}
        assert {m.header.frame_id for m in pushes} == {"world"}
        assert all(m.wrench.force.x == m.wrench.force.y == m.wrench.force.z == 0 for m in pushes)
        last = client.states[-1]
        assert list(last.name) == JOINTS
        assert np.allclose(last.position, Q0, atol=0.02), "PD + gravity should hold the pose"
        weight = probe.messages["/foot/wrench"][-1].wrench.force.z
        assert 20.0 < weight < 40.0, f"foot normal force {weight} N is not the robot's weight"
        urdf = probe.messages["/robot_description"]
        assert urdf and "<robot" in urdf[0].data
        assert sim.alive()


def test_malformed_commands_are_rejected_and_the_last_valid_one_held(ros_env, domain_id, tmp_path):
    valid = np.array([0.01, 0.02, -0.03, 0.04, 0.05])
    bad_kinds = [
        ("nan", lambda s: js(s, JOINTS, [math.nan, 0, 0, 0, 0])),
        ("inf", lambda s: js(s, JOINTS, [0, 0, math.inf, 0, 0])),
        ("short", lambda s: js(s, JOINTS[:4], [0, 0, 0, 0])),
        ("length mismatch", lambda s: js(s, JOINTS, [0, 0, 0])),
        ("unknown name", lambda s: js(s, [*JOINTS[:4], "elbow"], [0] * 5)),
        ("duplicate name", lambda s: js(s, [*JOINTS[:4], "knee"], [0] * 5)),
        ("no effort", lambda s: js(s, JOINTS, [])),
        ("array length", lambda s: Float64MultiArray(data=[0.0, 1.0])),
        ("array nan", lambda s: Float64MultiArray(data=[0.0, math.nan, 0.0, 0.0, 0.0])),
    ]

    def answer(stamp: int, q: np.ndarray, v: np.ndarray) -> Any:
        k = stamp // MS
        if k < 20:
            return valid
        return bad_kinds[k % len(bad_kinds)][1](stamp)

    # Held at the last valid (near-zero) torque, the leg falls after ~1.1 s of sim time (foot
    # tilt over 15 deg), an ERROR that once came before the status this test reads: the run
    # pauses itself at 0.3 s instead, and no wall-clock timeout can fire either.
    with (
        TopicProbe(domain_id) as probe,
        sim_process(ros_env, tmp_path, command_timeout=60.0, pause_at=0.3) as sim,
    ):
        client = LockstepClient(probe, answer)
        # Bad pushes on the way: none may stop the node.
        for bad in (
            "{not json",
            "[1, 2]",
            {"link": "nosuch", "force": [1, 0, 0], "duration": 0.1, "start": 1.0},
            {"link": "trunk", "force": [1e400, 0, 0], "duration": 0.1, "start": 1.0},
            {"link": "trunk", "force": [1, 0], "duration": 0.1, "start": 1.0},
            {"link": "trunk", "force": [1, 0, 0], "duration": 0.0, "start": 1.0},
            {"link": "trunk", "force": [1000.0, 0, 0], "duration": 0.1, "start": 1.0},
            {"link": "trunk", "force": [1, 0, 0], "duration": 0.1, "start": 1.0, "colour": 1},
            {"cancel": "yes"},
        ):
            client.push(bad)
        n = 20 + 3 * len(bad_kinds)
        run_steps(client, sim, n, 15.0)
        # Every malformed command was rejected: the applied torque stayed the last valid one.
        for msg in client.states[21:]:
            assert np.allclose(msg.effort, valid), f"step {msg.header.stamp}: {msg.effort}"
        status = client.wait_diagnostics(
            lambda d: int(d["commands_rejected"]) >= n - 20 and int(d["pushes_dropped"]) == 9,
            3.0,
        )
        assert status is not None, f"{client.diagnostics()[-1:]}\n{sim.output()}"
        assert status["level"] == 1, status  # WARN: rejected commands in the window
        assert int(status["commands_missed"]) == 0
        assert "rejected a command" in sim.output()
        assert "dropped push request" in sim.output()
        assert sim.alive()


def js(stamp: int, names: list[str], effort: list[float]) -> JointState:
    msg = JointState(name=names, effort=[float(x) for x in effort])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
    return msg


def test_two_lockstep_runs_with_the_same_inputs_are_bit_identical(ros_env, domain_id, tmp_path):
    push = {"id": 1, "link": "trunk", "force": [2.0, 0.0, 0.0], "start": 0.1, "duration": 0.125}
    runs = []
    for run in range(2):
        with (
            TopicProbe(domain_id) as probe,
            sim_process(
                ros_env, tmp_path, name=f"sim{run}", command_timeout=5.0, start_paused=True
            ) as sim,
        ):
            client = LockstepClient(probe)
            # Paused until the push is in: the sim holds step 0 (the /clock repeats tell when it
            # is up), then runs.
            assert client.spin_until(lambda c=client: c.probe.messages["/clock"], 10.0), (
                sim.output()
            )
            client.push(push)
            response = probe.call(SetBool, "/sim/set_pause", SetBool.Request(data=False))
            assert response is not None and response.success
            run_steps(client, sim, 400, 15.0)
            wait_for_topics(client, ("/foot/wrench",), 400)
            wait_for_topics(client, ("/sim/applied_wrench",), 225)  # the push's end
            states = {}
            for m in client.states:
                states.setdefault(stamp_to_ns(m.header.stamp), m)
            runs.append(
                [
                    (s, bytes(m.position), bytes(m.velocity), bytes(m.effort))
                    for s, m in sorted(states.items())
                    if s <= 400 * MS
                ]
            )
            changes = {
                stamp_to_ns(m.header.stamp) // MS: (m.header.frame_id, m.wrench.force.x)
                for m in probe.messages["/sim/applied_wrench"]
            }
            assert sorted(changes) == [0, 100, 225]  # on change: state 0, the push's ends
            applied = held_by_step(changes.items(), 400)
            pushed = sorted(k for k, (frame, fx) in applied.items() if frame == "trunk")
            assert pushed == list(range(100, 225)), pushed[:3] + pushed[-3:]
            assert all(applied[k][1] == 2.0 for k in pushed)
            # The ankle sensor's topic is published only when asked (publish_ankle_wrench).
            assert probe.node.count_publishers("/foot/ankle_wrench") == 0
            assert not probe.messages["/foot/ankle_wrench"]
    assert len(runs[0]) == 401
    assert runs[0] == runs[1]


def test_pause_reset_and_runtime_parameters(ros_env, domain_id, tmp_path):
    with TopicProbe(domain_id) as probe, sim_process(ros_env, tmp_path, command_timeout=5.0) as sim:
        client = LockstepClient(probe)
        run_steps(client, sim, 100, 15.0)
        response = probe.call(SetBool, "/sim/set_pause", SetBool.Request(data=True))
        assert response is not None and response.success and "paused" in response.message
        # The answer names the last state published: it arrives, and nothing after it.
        stamp = paused_stamp_ns(response.message)
        assert stamp is not None and stamp % MS == 0, response.message
        paused_at = stamp // MS
        assert client.spin_until(lambda: client.latest_step() >= paused_at, 5.0 * TIMEOUT_SCALE)
        client.spin_until(lambda: False, 0.3)
        assert client.latest_step() == paused_at, "stepped while paused"
        response = probe.call(SetBool, "/sim/set_pause", SetBool.Request(data=False))
        assert response.success and "running" in response.message
        run_steps(client, sim, paused_at + 50, 5.0)

        # Reset: time back to 0, the initial pose again.
        n_before = len(client.states)
        response = probe.call(Trigger, "/sim/reset", Trigger.Request())
        assert response is not None and response.success, response
        assert client.spin_until(
            lambda: any(stamp_to_ns(m.header.stamp) == 0 for m in client.states[n_before:]), 5.0
        )
        first = next(m for m in client.states[n_before:] if stamp_to_ns(m.header.stamp) == 0)
        assert np.allclose(first.position, Q0, atol=1e-9)

        # Runtime parameters: refused with a reason, or taken.
        bad = client.set_parameters("sim", command_timeout=-1.0)
        assert not bad[0].successful and "command_timeout" in bad[0].reason
        bad = client.set_parameters("sim", mode="fast")
        assert not bad[0].successful and "lockstep" in bad[0].reason
        bad = client.set_parameters("sim", timeout_torque="brake")
        assert not bad[0].successful and "damping" in bad[0].reason
        bad = client.set_parameters("sim", initial_positions=[0.0, 0.1])
        assert not bad[0].successful and "initial_positions" in bad[0].reason
        good = client.set_parameters("sim", command_timeout=2.0, timeout_torque="damping")
        assert all(r.successful for r in good), good
        # The protocol resumes after the reset (state 0 answered).
        client._sent.clear()
        run_steps(client, sim, 20, 5.0)
        assert sim.alive()


def test_invalid_start_up_parameters_exit_non_zero_with_the_reason(ros_env, tmp_path):
    cases = {
        "mode": ("fast", "mode='fast' must be one of lockstep, realtime"),
        "initial_positions": ([0.0, 0.1], "initial_positions has 2 values"),
        "gravty": (1.0, "unknown parameter(s) gravty"),
        "answer_window": (1.5, "answer_window=1.5 is out of range"),
    }
    procs = {
        key: NodeProcess(
            [console_script("apc_sim"), *ros_args(**{key: value})], ros_env, tmp_path, key
        )
        for key, (value, _) in cases.items()
    }
    for key, (_, reason) in cases.items():
        procs[key].assert_refused(reason)


def test_realtime_steps_on_the_wall_clock_and_times_out_to_zero_torque(
    ros_env, domain_id, tmp_path
):
    import time

    with (
        TopicProbe(domain_id) as probe,
        sim_process(ros_env, tmp_path, mode="realtime", command_timeout=0.05) as sim,
    ):
        client = LockstepClient(probe)
        run_steps(client, sim, 50, 15.0)
        t0, k0 = time.monotonic(), client.latest_step()
        run_steps(client, sim, k0 + 1500, 5.0)
        rate = (client.latest_step() - k0) / (time.monotonic() - t0)
        assert rate > 100.0, f"realtime rate {rate:.0f} steps/s"  # it steps on its own
        # Realtime never runs ahead of the wall clock (lockstep with this client runs faster):
        # judged on the sim's own real-time factor over its 1 s windows (a window may hold a
        # catch-up burst of at most 20 steps), not on when this probe saw the states, which can
        # lag (a lag at the start that is gone at the end read as 1051 steps/s once, with one
        # core busy). The rate on an idle machine is measured by `make bench`.
        timing = client.wait_diagnostics(lambda d: d["latency_p50 [ms]"] != "nan", 3.0)
        assert timing is not None and timing["mode"] == "realtime"
        assert float(timing["real_time_factor"]) <= 1.0 + 20 / 1000 + 0.005, timing
        # Stepping and answered, the realtime loop still serves its services and publishes a
        # status every second (the answering goes on inside `call`, which spins the probe).
        n_status = len(client.diagnostics())
        request = GetParameters.Request(names=["command_timeout"])
        response = probe.call(GetParameters, "/sim/get_parameters", request,
                              timeout=5.0 * TIMEOUT_SCALE)
        assert response is not None, "no answer from /sim/get_parameters while answered"
        assert response.values[0].double_value == 0.05
        assert client.spin_until(lambda: len(client.diagnostics()) >= n_status + 2,
                                 4.0 * TIMEOUT_SCALE), "fewer than 2 statuses while answered"
        # The controller stops: the sim keeps stepping and applies zero torque after 50 ms.
        client.hold = True
        k_stop = client.latest_step()
        run_steps(client, sim, k_stop + 600, 6.0)
        # Zero from 50 ms after the last command *arrived*: one still in flight at the stop
        # (late under load) restarts that clock, so judge the last 200 steps (>= 200 ms).
        tail = [m for m in client.states if stamp_to_ns(m.header.stamp) > (k_stop + 400) * MS]
        assert len(tail) >= 100 and all(not any(m.effort) for m in tail), (
            f"{sum(1 for m in tail if any(m.effort))} of {len(tail)} with torque")
        status = client.wait_diagnostics(lambda d: d["timeout_active"] == "true", 3.0)
        assert status is not None and status["level"] == 2, client.diagnostics()[-1:]
        assert "command timeout" in status["message"]
        assert int(status["commands_late"]) > 0
        print(
            f"realtime: {rate:.0f} steps/s, latency p50 {timing['latency_p50 [ms]']} ms, "
            f"p99 {timing['latency_p99 [ms]']} ms, late {timing['commands_late']}"
        )
        assert sim.alive()


def test_a_realtime_sim_that_cannot_keep_up_still_reports_and_answers(
    ros_env, domain_id, tmp_path
):
    """Steps of 0.01 ms (the smallest `time_step` allowed) take longer than their period, so the
    realtime loop is always due to step: its /diagnostics and services must still get their
    turn (before the fix they got none while it was behind: no status for over 10 s in a CI
    run). 0.1 ms steps, as this test had, measured the machine: one publish fewer per step and a
    fast host gave a real-time factor of 0.92 there, so the sim could nearly keep up."""
    import time

    with (
        TopicProbe(domain_id) as probe,
        sim_process(ros_env, tmp_path, mode="realtime", time_step=0.00001,
                    command_timeout=0.05) as sim,
    ):  # fmt: skip
        client = LockstepClient(probe)
        run_steps(client, sim, 20, 15.0)  # the first commands start it
        client.hold = True
        t0 = time.monotonic()
        assert client.spin_until(lambda: len(client.diagnostics()) >= 3, 6.0 * TIMEOUT_SCALE), \
            f"{len(client.diagnostics())} statuses in {time.monotonic() - t0:.0f} s"
        behind = client.diagnostics()[-1]
        # it cannot keep up indeed: far below real time, and resynchronised (> 20 steps behind)
        assert float(behind["real_time_factor"]) < 0.9 and int(behind["overruns"]) > 0, behind
        response = probe.call(SetBool, "/sim/set_pause", SetBool.Request(data=True))
        assert response is not None and response.success, "no answer from /sim/set_pause"
        print(f"behind (real-time factor {behind['real_time_factor']}, "
              f"{behind['overruns']} overruns): statuses and ~/set_pause answered")
        assert sim.alive()


def test_a_state_published_late_keeps_its_answer_window(ros_env, domain_id, tmp_path):
    """The realtime sim is stopped (SIGSTOP) for 10 ms, ten times: each time it wakes 10 steps
    behind and catches up. With ``answer_window`` 0 those steps go back to back, each state
    stepped past before this client can answer it; with the window each waits, at most 0.9 of
    a step, for its answer, and the next state is the one the answer was applied to: the
    sim's hiccup is not counted against the controller. Judged per catch-up step from the
    states' ``effort`` (the torque applied on the step before, ideal actuators here) against
    this client's answer to the state before."""
    import signal
    import time

    freezes, catch_up = 10, 8

    def own_answers_after_freezes(client: LockstepClient, pid: int) -> tuple[int, int]:
        """(catch-up steps taken with their state's own answer, catch-up steps judged)."""
        before = []
        for _ in range(freezes):
            before.append(client.latest_step())
            os.kill(pid, signal.SIGSTOP)
            time.sleep(0.010)
            os.kill(pid, signal.SIGCONT)
            client.spin_until(lambda: False, 0.15)
        effort = {stamp_to_ns(m.header.stamp) // MS: np.asarray(m.effort) for m in client.states}
        hits = judged = 0
        for k0 in before:
            for k in range(k0 + 1, k0 + 1 + catch_up):
                sent = client._sent.get(k * MS)
                if sent is None or k + 1 not in effort:
                    continue  # not answered at all, or not received: not judged
                judged += 1
                hits += bool(np.allclose(effort[k + 1], sent.effort, rtol=0.0, atol=1e-12))
        return hits, judged

    with (
        TopicProbe(domain_id) as probe,
        sim_process(ros_env, tmp_path, mode="realtime", answer_window=0.0) as sim,
    ):
        client = LockstepClient(probe)
        run_steps(client, sim, 200, 15.0)
        without, judged0 = own_answers_after_freezes(client, sim.proc.pid)
        assert all(r.successful for r in client.set_parameters("sim", answer_window=0.9))
        within, judged1 = own_answers_after_freezes(client, sim.proc.pid)
        print(f"catch-up steps with their state's own answer, {freezes} freezes of 10 ms: "
              f"{without} of {judged0} without the answer window, {within} of {judged1} with "
              "0.9 of a step")
        assert judged0 >= freezes * catch_up // 2 and judged1 >= freezes * catch_up // 2
        # Without: 0 of 80 in every run seen. With: 59-73 of 80, 30-38 with a core kept busy
        # (this client, in Python, then often answers later than 0.9 of a step).
        assert without <= 0.1 * judged0, (without, judged0)  # stepped past at once
        assert within >= 0.25 * judged1, (within, judged1)
        assert sim.alive()


def test_fuzzed_commands_and_push_requests_never_stop_the_node(ros_env, domain_id, tmp_path):
    rng = np.random.default_rng(7)
    names_pool = [*JOINTS, "elbow", "", "knee "]
    specials = [math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0, 1.0]

    def random_values(n: int) -> list[float]:
        return [float(rng.choice(specials)) if rng.random() < 0.3 else float(rng.normal())
                for _ in range(n)]  # fmt: skip

    def random_push() -> str:
        if rng.random() < 0.2:
            return "".join(chr(int(c)) for c in rng.integers(32, 127, int(rng.integers(0, 40))))
        request: dict[str, Any] = {}
        for key in ("link", "force", "offset", "start", "duration", "cancel", "extra"):
            if rng.random() < 0.6:
                options = [
                    str(rng.choice(names_pool)),
                    random_values(int(rng.integers(0, 5))),
                    float(rng.choice(specials)),
                    True,
                    None,
                    int(rng.integers(-5, 5)),
                ]
                request[key] = options[int(rng.integers(0, len(options)))]  # fmt: skip
        return json.dumps(request)

    with TopicProbe(domain_id) as probe, sim_process(ros_env, tmp_path, command_timeout=5.0) as sim:
        client = LockstepClient(probe)
        run_steps(client, sim, 50, 15.0)
        assert client.spin_until(lambda: client.pub_array.get_subscription_count() > 0, 5.0)
        client.push({"link": "trunk", "force": [0, 0, 0], "duration": 0.001})  # matched
        for _ in range(1000):
            k = client.latest_step()
            n = int(rng.integers(0, 8))
            names = [str(rng.choice(names_pool)) for _ in range(n)]
            stamp = max(0, k + int(rng.integers(-3, 3))) * MS
            client.pub.publish(js(stamp, names, random_values(int(rng.integers(0, 8)))))
            client.pub_array.publish(Float64MultiArray(data=random_values(int(rng.integers(0, 8)))))
            client.pub_push.publish(String(data=random_push()))
            # One burst per step: the sim's readers keep the last 10 messages of each topic.
            client.spin_until(lambda k=k: client.latest_step() > k, 1.0)
        k = client.latest_step()
        run_steps(client, sim, k + 200, 10.0)
        tail = client.states[-100:]
        assert all(
            np.all(np.isfinite(m.position)) and np.all(np.isfinite(m.velocity)) for m in tail
        )
        assert all(np.all(np.abs(m.effort) <= 2.0) for m in tail), "effort limits"
        status = client.wait_diagnostics(
            lambda d: int(d["commands_rejected"]) > 500 and int(d["pushes_dropped"]) > 500, 3.0
        )
        assert status is not None, [{k: v for k, v in d.items() if "command" in k or "push" in k}
                                    for d in client.diagnostics()[-1:]]  # fmt: skip
        assert sim.alive()


def _sim_status(probe: TopicProbe) -> dict[str, str] | None:
    """The newest ``sim: simulator`` status values on /diagnostics, or None."""
    for array in reversed(probe.messages["/diagnostics"]):
        for s in array.status:
            if s.name.startswith("sim"):
                return {kv.key: kv.value for kv in s.values}
    return None


def test_a_repeated_push_request_is_acknowledged_and_applied_once(ros_env, domain_id, tmp_path):
    """The sender's re-send of a request it saw no acknowledgement for (lost at a late match)
    must not push twice: the sim lists the id on /sim/accepted_pushes and takes a repeat as the
    same request; a reset empties the list."""
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    with TopicProbe(domain_id) as probe, sim_process(ros_env, tmp_path, start_paused=True):
        acks: list[list[tuple[int, int]]] = []
        probe.node.create_subscription(
            String, "/sim/accepted_pushes", lambda m: acks.append(accepted_from_json(m.data)),
            latched)
        probe.subscribe("/diagnostics", DiagnosticArray, 100)
        pub = probe.node.create_publisher(
            String, "/sim/push", QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        assert probe.spin_until(lambda: pub.get_subscription_count() >= 1 and acks, 15.0)
        assert acks[-1] == []
        text = push_to_json(5, Push(link="trunk", force=(1.0, 0.0, 0.0), start=0.5,
                                    duration=0.1))
        # Sent until acknowledged (the first may be lost, as at any late match), then twice more.
        for _ in range(50):
            pub.publish(String(data=text))
            if probe.spin_until(lambda: acks[-1] == [(5, 500)], 0.2):
                break
        assert acks[-1] == [(5, 500)], acks[-3:]
        for _ in range(2):
            pub.publish(String(data=text))
        n_acks = len(acks)
        assert probe.spin_until(lambda: len(acks) > n_acks, 5.0)  # acknowledged again
        assert acks[-1] == [(5, 500)]
        mark = len(probe.messages["/diagnostics"])
        assert probe.spin_until(lambda: len(probe.messages["/diagnostics"]) > mark + 1, 5.0)
        status = _sim_status(probe)
        assert status is not None
        assert (status["pushes_accepted"], status["pushes_dropped"]) == ("1", "0"), status

        response = probe.call(Trigger, "/sim/reset", Trigger.Request())
        assert response is not None and response.success
        assert probe.spin_until(lambda: acks[-1] == [], 5.0), acks[-3:]


def test_the_actuator_parameters_come_from_simconfig():
    """Declared from the dataclass: default ideal, a description with the unit, a range."""
    from sim_bridge.sim_settings import SIM_RANGES, sim_param_specs

    specs = {s.name: s for s in sim_param_specs()}
    for name in ("actuator_time_constant", "actuator_delay"):
        assert specs[name].default == 0.0
        assert "[s]" in specs[name].description
        assert specs[name].range == SIM_RANGES[name]


def test_joint_state_effort_is_the_torque_after_the_actuator_lag(ros_env, domain_id, tmp_path):
    """With ``actuator_time_constant`` the effort of state k + 1 is the lag's mean over step k
    of the (clamped) commands sent, not the command itself."""
    T = 0.02
    with (
        TopicProbe(domain_id) as probe,
        sim_process(ros_env, tmp_path, command_timeout=5.0, actuator_time_constant=T) as sim,
    ):
        client = LockstepClient(probe)
        run_steps(client, sim, 100, 15.0)
        client.hold = True
        client.spin_until(lambda: False, 0.2)
    by_stamp = {stamp_to_ns(s.header.stamp): np.asarray(s.effort) for s in client.states}
    keep = math.exp(-0.001 / T)
    mean = T / 0.001 * (1.0 - keep)
    lag = None
    differ = False
    for k, stamp in enumerate(client.answered[:100]):
        u = np.clip(np.asarray(client._sent[stamp].effort), -2.0, 2.0)
        lag = u.copy() if lag is None else lag  # steady state with the first command
        applied = u + mean * (lag - u)
        lag = u + keep * (lag - u)
        effort = by_stamp[stamp + MS]
        np.testing.assert_allclose(effort, applied, rtol=0.0, atol=1e-12, err_msg=f"step {k}")
        differ = differ or not np.allclose(effort, u, atol=1e-6)
    assert differ, "the lag never changed the torque"


def test_the_wakeup_latency_request_is_held_in_realtime_mode_only(ros_env, domain_id, tmp_path):
    """``cpu_wakeup_latency`` (0 by default): a request on the kernel's CPU latency QoS while
    the sim runs in realtime mode, none in lockstep (where the sim must not starve the
    others), released on a switch to lockstep and when the process ends."""
    before = cpu_latency_in_force()
    if before is None:
        pytest.skip("/dev/cpu_dma_latency not readable and writable here")
    if before == 0:
        pytest.skip("another process holds a 0 µs request: nothing to tell apart")
    with sim_process(ros_env, tmp_path, "lockstep", start_paused=True) as sim:
        assert sim.wait_for_output("simulating"), sim.output()
        assert cpu_latency_in_force() == before
    with (
        sim_process(ros_env, tmp_path, "realtime", mode="realtime", start_paused=True) as sim,
        TopicProbe(domain_id) as probe,
    ):
        assert sim.wait_for_output("simulating"), sim.output()
        assert cpu_latency_in_force() == 0, sim.output()
        client = LockstepClient(probe)
        assert all(r.successful for r in client.set_parameters("sim", mode="lockstep"))
        assert cpu_latency_in_force() == before
        assert all(r.successful for r in client.set_parameters("sim", mode="realtime"))
        assert cpu_latency_in_force() == 0
    assert cpu_latency_in_force() == before
    with sim_process(ros_env, tmp_path, "realtime_off", mode="realtime", start_paused=True,
                     cpu_wakeup_latency=-1) as sim:  # fmt: skip
        assert sim.wait_for_output("simulating"), sim.output()
        assert cpu_latency_in_force() == before
