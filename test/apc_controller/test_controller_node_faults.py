"""The controller node under bad input, fed by a test publisher (no simulator).

The test process plays the simulator: it publishes ``/foot/wrench``, ``/sim/foot_pose`` and
``/joint_states`` itself, with the stamps, gaps and garbage of each fault, and checks what the
``apc_controller`` process answers on ``/joint_commands`` and says on ``/diagnostics``. Expected
torques come from an in-process `ApcController` given the same state: the node must send exactly
what the core computes, or the documented fallback (damping once fallen), and never stop.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped, WrenchStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_process import NodeProcess, TopicProbe
from sensor_msgs.msg import JointState

from apc_controller.controller import ApcController, RobotState
from apc_controller.controller_config import ControllerConfig
from msg_tools.cdr import joint_state_cdr
from msg_tools.conversions import ConversionError, joint_state_to_arrays, ns_to_stamp, stamp_to_ns

pytestmark = pytest.mark.ros

JOINTS = ["ankle_roll", "ankle_pitch", "knee", "hip_pitch", "hip_roll"]
Q0 = np.array([0.0, 0.2, -0.4, 0.2, 0.0])
STANDING = np.array([0.0, 0.0, 29.5, 0.0, -0.33, 0.0])  # the robot's weight over its COM
MS = 1_000_000
LIMIT = 2.0  # [N·m] effort limit of every joint (config defaults)
FALL_DAMPING = 0.05  # [N·m·s/rad] node default
DEEP = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)
STATE_TIMEOUT = 0.3  # [s] given to the node: silence is reported quickly


class FakeSim:
    """Publishes what the simulator would, collects the controller's answers."""

    def __init__(self, probe: TopicProbe) -> None:
        self.probe = probe
        node = probe.node
        self.pub_state = node.create_publisher(JointState, "/joint_states", DEEP)
        self.pub_wrench = node.create_publisher(WrenchStamped, "/foot/wrench", DEEP)
        self.pub_pose = node.create_publisher(PoseStamped, "/sim/foot_pose", DEEP)
        self.answers: dict[int, list[JointState]] = {}
        self.n_answers = 0
        node.create_subscription(JointState, "/joint_commands", self._on_command, DEEP)
        probe.subscribe("/diagnostics", DiagnosticArray, 100)

    def _on_command(self, msg: JointState) -> None:
        self.answers.setdefault(stamp_to_ns(msg.header.stamp), []).append(msg)
        self.n_answers += 1

    def connected(self, timeout: float = 20.0) -> bool:
        return self.probe.spin_until(
            lambda: self.pub_state.get_subscription_count() >= 1
            and self.pub_wrench.get_subscription_count() >= 1
            and self.pub_pose.get_subscription_count() >= 1
            and self.probe.node.count_publishers("/joint_commands") >= 1,
            timeout,
        )

    # -- publishing --------------------------------------------------------------------------

    def wrench(self, stamp: int, values: np.ndarray = STANDING) -> None:
        msg = WrenchStamped()
        ns_to_stamp(stamp, msg.header.stamp)
        msg.header.frame_id = "sole"
        f, m = msg.wrench.force, msg.wrench.torque
        f.x, f.y, f.z, m.x, m.y, m.z = (float(x) for x in values)
        self.pub_wrench.publish(msg)

    def pose(self, stamp: int, tilt_deg: float = 0.0, quat: Any = None) -> None:
        """Sole pose: flat, or tilted about x by ``tilt_deg``, or the raw ``quat`` (x, y, z, w)."""
        msg = PoseStamped()
        ns_to_stamp(stamp, msg.header.stamp)
        msg.header.frame_id = "world"
        if quat is None:
            half = math.radians(tilt_deg) / 2.0
            quat = (math.sin(half), 0.0, 0.0, math.cos(half))
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = (float(x) for x in quat)
        self.pub_pose.publish(msg)

    def state(self, stamp: int, q: Any = Q0, v: Any = None, names: Any = None) -> JointState:
        msg = JointState(name=list(JOINTS if names is None else names))
        ns_to_stamp(stamp, msg.header.stamp)
        msg.position = [float(x) for x in q]
        msg.velocity = [float(x) for x in (np.zeros(len(q)) if v is None else v)]
        msg.effort = [0.0] * len(msg.position) if names is None else []
        self.pub_state.publish(msg)
        return msg

    def step(self, stamp: int, q: Any = Q0, v: Any = None, wrench: Any = STANDING,
             tilt_deg: float = 0.0) -> JointState:
        """One simulator step (wrench, pose, then the state, as apc_sim does); the answer."""
        if wrench is not None:
            self.wrench(stamp, wrench)
        self.pose(stamp, tilt_deg)
        self.state(stamp, q, v)
        answer = self.wait_answer(stamp)
        # Before the first answer ever arrives, the controller's reply may precede the match of
        # our reader (discovery is not symmetric): re-send, as apc_sim re-sends state 0.
        for _ in range(5):
            if answer is not None or self.n_answers:
                break
            self.state(stamp, q, v)
            answer = self.wait_answer(stamp, timeout=2.0)
        assert answer is not None, (
            f"state {stamp} not answered; {self.n_answers} answers, "
            f"the last for {sorted(self.answers)[-3:]}"
        )
        return answer

    # -- waiting -----------------------------------------------------------------------------

    def wait_answer(self, stamp: int, count: int = 1, timeout: float = 5.0) -> JointState | None:
        ok = self.probe.spin_until(lambda: len(self.answers.get(stamp, ())) >= count, timeout)
        return self.answers[stamp][count - 1] if ok else None

    def diagnostics(self) -> list[tuple[int, str, dict[str, str]]]:
        out = []
        for array in self.probe.messages["/diagnostics"]:
            for s in array.status:
                if s.name == "apc_controller":
                    level = s.level if isinstance(s.level, int) else s.level[0]
                    out.append((level, s.message, {kv.key: kv.value for kv in s.values}))
        return out

    def wait_diagnostics(self, condition: Any, timeout: float = 4.0) -> tuple | None:
        """The first apc_controller status published from now on that satisfies ``condition``."""
        start = len(self.diagnostics())
        found: list[tuple] = []

        def check() -> bool:
            found[:] = [d for d in self.diagnostics()[start:] if condition(d)]
            return bool(found)

        return found[0] if self.probe.spin_until(check, timeout) else None

    def feed_until(self, stamp: int, condition: Any, timeout: float = 5.0,
                   since: int | None = None) -> tuple[Any, int]:
        """Step normally from ``stamp`` on (1 ms apart) until an apc_controller status published
        from now on (or since status number ``since``) satisfies ``condition``; returns (that
        status or None, the next stamp)."""
        start = len(self.diagnostics()) if since is None else since
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.step(stamp)
            stamp += MS
            for d in self.diagnostics()[start:]:
                if condition(d):
                    return d, stamp
        return None, stamp


def healthy(d: tuple) -> bool:
    """OK, or only the step-time WARN (p99 > 500 us: CPU load of a shared machine, not a fault)."""
    level, message, _ = d
    return level == 0 or (level == 1 and message.startswith("step p99"))


def efforts(msg: JointState) -> np.ndarray:
    assert list(msg.name) == JOINTS
    return np.asarray(msg.effort)


def expected_tau(core: ApcController, stamp: int, q: Any = Q0, v: Any = None,
                 wrench: Any = STANDING) -> np.ndarray:
    state = RobotState(time=stamp * 1e-9, q=np.asarray(q, dtype=float),
                       v=np.zeros(5) if v is None else np.asarray(v, dtype=float),
                       foot_wrench=None if wrench is None else np.asarray(wrench, dtype=float))
    return core.step(state).tau


def assert_safe(msg: JointState) -> None:
    tau = efforts(msg)
    assert tau.shape == (5,) and np.all(np.isfinite(tau)), tau
    assert np.all(np.abs(tau) <= LIMIT), tau


def start_controller(ros_env: dict[str, str], tmp_path: Any, *params: str) -> NodeProcess:
    """An ``apc_controller`` process with ``params`` (``name:=value``). The fake sim is silent
    until a test steps it, so the inputs are not moved meanwhile (``input_reconnect_after``
    0, unless ``params`` set it: the last value given wins); every state is explained
    (``explain_period`` 0: the tests read the measured ZMP of the states they send)."""
    args = [sys.executable, "-m", "apc_controller.controller_node", "--ros-args",
            "-p", "input_reconnect_after:=0.0", "-p", "explain_period:=0.0"]
    for param in params:
        args += ["-p", param]
    return NodeProcess(args, ros_env, tmp_path, "controller")


@contextmanager
def controller_with_fake_sim(
    ros_env: dict[str, str], domain_id: int, tmp_path: Any, *params: str
) -> Iterator[tuple[FakeSim, NodeProcess]]:
    """A controller node (``state_timeout`` `STATE_TIMEOUT`, plus ``params``) and a `FakeSim`
    connected to it; the node must stop cleanly, without a traceback."""
    ctrl = start_controller(ros_env, tmp_path, f"state_timeout:={STATE_TIMEOUT}", *params)
    probe = TopicProbe(domain_id)
    sim = FakeSim(probe)
    try:
        assert sim.connected(), ctrl.output()[-3000:]
        yield sim, ctrl
    finally:
        probe.close()
        code = ctrl.stop()
        out = ctrl.log_path.read_text(errors="replace")
        assert "Traceback" not in out, out[-3000:]
        assert code in (0, -2, 130), out[-3000:]


@pytest.fixture
def fake_sim(ros_env, domain_id, tmp_path):
    with controller_with_fake_sim(ros_env, domain_id, tmp_path) as pair:
        yield pair


def test_stamps_wrench_faults_and_silence_are_counted_and_answered_safely(fake_sim):
    sim, ctrl = fake_sim
    core = ApcController(ControllerConfig())
    rng = np.random.default_rng(1)
    t0 = 1000 * MS  # 1 s: well away from a reset to 0

    # Normal steps: one answer each, exactly the core's torque for the same state.
    for k in range(20):
        q = Q0 + rng.normal(scale=0.01, size=5)
        v = rng.normal(scale=0.05, size=5)
        got = efforts(sim.step(t0 + k * MS, q, v))
        np.testing.assert_allclose(got, expected_tau(core, t0 + k * MS, q, v), rtol=0, atol=1e-12)
    # OK while fed normally (once the wrench topic has matched too: until then, states are
    # answered with a stale wrench, and that is a WARN).
    ready, k = sim.feed_until(t0 + 20 * MS, lambda d: d[2]["wrench_ready"] == "true")
    assert ready is not None, sim.diagnostics()[-1:]
    status, k = sim.feed_until(k, lambda d: True)
    assert status is not None and healthy(status), status
    last = k - MS

    # Duplicate stamp (the sim re-sends a state): answered again with the same command.
    sim.state(last, Q0)
    again = sim.wait_answer(last, count=2)
    assert again is not None and bytes(again.effort) == bytes(sim.answers[last][0].effort)

    # Out of order: a state older than the last one (not a reset) is dropped, not answered.
    sim.wrench(last - 5 * MS)
    sim.state(last - 5 * MS, Q0 + 0.3)
    sim.probe.spin_until(lambda: False, 0.005)  # taken before the next state overwrites it
    k = last + MS
    got = efforts(sim.step(k, Q0))
    np.testing.assert_allclose(got, expected_tau(core, k, Q0), rtol=0, atol=1e-12)
    assert len(sim.answers[last - 5 * MS]) == 1, "an out-of-order state was answered"

    # Mismatched stamps: the wrench of the previous step, and one from the future.
    mark = len(sim.diagnostics())
    sim.wrench(k + 5 * MS)  # arrives first, stamped ahead
    for j in range(2, 6):
        sim.state(k + j * MS, Q0)  # no wrench of their own
        assert_safe(sim.wait_answer(k + j * MS))
    # Missing wrench altogether for a while, and a non-finite wrench: answered, safe.
    sim.wrench(k + 6 * MS, np.array([np.nan, 0, 29.5, 0, 0, 0]))
    for j in range(6, 30):
        sim.pose(k + j * MS)
        sim.state(k + j * MS, Q0)
        assert_safe(sim.wait_answer(k + j * MS))
    k += 29 * MS

    # Malformed poses (non-finite, not unit norm) must not latch a fall.
    for quat in ((math.nan, 0.0, 0.0, 1.0), (3.0, 0.0, 0.0, 0.0)):
        sim.pose(k + MS, quat=quat)
        sim.probe.spin_until(lambda: False, 0.005)  # taken before the next pose overwrites it
    got = efforts(sim.step(k + MS, Q0))
    np.testing.assert_allclose(got, expected_tau(core, k + MS, Q0), rtol=0, atol=1e-12)
    k += MS

    status, k = sim.feed_until(k + MS, lambda d: int(d[2]["rejected_wrench"]) >= 1, since=mark)
    assert status is not None, sim.diagnostics()[-1:]
    level, message, values = status
    assert level == 1 and "rejected inputs" in message, status  # WARN: in this period
    assert int(values["duplicate_states"]) == 1
    assert int(values["out_of_order_states"]) == 1
    assert int(values["time_jumps"]) == 0
    assert int(values["stale_wrench"]) >= 3 + 24
    assert int(values["rejected_pose"]) == 2
    assert values["fallen"] == "false"

    # Silence on /joint_states: WARN after state_timeout, and back to OK once fed again.
    silent = sim.wait_diagnostics(lambda d: "no state" in d[1])
    assert silent is not None and silent[0] == 1, sim.diagnostics()[-2:]
    status, k = sim.feed_until(k, lambda d: "no state" not in d[1])
    assert status is not None and healthy(status), sim.diagnostics()[-2:]

    # Sim reset: time jumps back to 0, the node resets and answers as a fresh controller would.
    fresh = ApcController(ControllerConfig())
    for j in range(5):
        got = efforts(sim.step(j * MS, Q0))
        np.testing.assert_array_equal(got, expected_tau(fresh, j * MS, Q0))
    status, _ = sim.feed_until(5 * MS, lambda d: int(d[2]["time_jumps"]) == 1)
    assert status is not None and healthy(status), sim.diagnostics()[-1:]
    assert ctrl.alive()


def test_state_0_answered_before_its_wrench_is_answered_again_once_the_wrench_arrives(fake_sim):
    """At start-up each topic matches on its own: apc_sim re-sends state 0 until it steps, and
    the first answers may come before the wrench topic has matched. The node then answers state
    0 afresh with its wrench, and says so on /diagnostics (the bringup waits for it)."""
    sim, _ = fake_sim
    sim.probe.subscribe("/apc/zmp", PointStamped, DEEP)
    zmps = sim.probe.messages["/apc/zmp"]

    def zmps_of_0() -> list:
        return [m.point for m in zmps if stamp_to_ns(m.header.stamp) == 0]

    for _ in range(10):  # state 0 with no wrench ever sent, re-sent until answered
        sim.state(0, Q0)
        if sim.probe.spin_until(lambda: zmps_of_0(), 2.0):
            break
    assert zmps_of_0() and all(math.isnan(p.x) for p in zmps_of_0())  # no wrench: no ZMP
    no_wrench = sim.wait_diagnostics(lambda d: True)
    assert no_wrench is not None and no_wrench[2]["wrench_ready"] == "false", no_wrench

    sim.wrench(0)
    sim.probe.spin_until(lambda: False, 0.005)  # taken before the state
    sim.state(0, Q0)
    assert sim.probe.spin_until(lambda: math.isfinite(zmps_of_0()[-1].x), 5.0), zmps_of_0()[-3:]
    # The ZMP of the standing wrench: x = -tau_y / f_z [m].
    assert zmps_of_0()[-1].x == pytest.approx(-STANDING[4] / STANDING[2], abs=1e-12)
    ready = sim.wait_diagnostics(lambda d: d[2]["wrench_ready"] == "true")
    assert ready is not None and int(ready[2]["duplicate_states"]) >= 1, sim.diagnostics()[-1:]
    # The run goes on normally from there.
    core = ApcController(ControllerConfig())
    expected_tau(core, 0, Q0)
    np.testing.assert_allclose(efforts(sim.step(MS, Q0)), expected_tau(core, MS, Q0),
                               rtol=0, atol=1e-12)


def test_a_state_that_arrives_before_its_wrench_is_answered_with_that_wrench(
    ros_env, domain_id, tmp_path
):
    """The topics are delivered independently: a state whose wrench is still on the way waits
    for it (an exact time synchronizer), so its ZMP is its own, never the previous step's.
    The wait is bounded by ``wrench_timeout``: 5 s here rather than the default 0.1 s, so that
    the test judges the pairing, not the machine's delivery time (a fresh-clone CI once saw a
    state answered with the step before's wrench, which a 0.1 s wait run out on a loaded
    machine explains); the timeout has tests of its own."""
    with controller_with_fake_sim(ros_env, domain_id, tmp_path, "wrench_timeout:=5.0") as pair:
        _check_state_before_wrench(pair[0])


def _check_state_before_wrench(sim: FakeSim) -> None:
    sim.probe.subscribe("/apc/zmp", PointStamped, DEEP)
    t = 6000 * MS
    ready, k = sim.feed_until(t, lambda d: d[2]["wrench_ready"] == "true")
    assert ready is not None, sim.diagnostics()[-1:]
    stale_before = int(sim.wait_diagnostics(lambda d: True)[2]["stale_wrench"])
    for j in range(20):
        shifted = STANDING.copy()
        shifted[4] = -0.001 * (j + 1) * STANDING[2]  # ZMP x = (j + 1) mm
        sim.pose(k)
        sim.state(k, Q0)  # first
        sim.probe.spin_until(lambda: False, 0.005)
        sim.wrench(k, shifted)  # then its wrench
        assert sim.wait_answer(k) is not None
        def answered(k: int = k) -> bool:
            return any(stamp_to_ns(m.header.stamp) == k for m in sim.probe.messages["/apc/zmp"])

        assert sim.probe.spin_until(answered, 5.0)
        zmp = next(m.point for m in sim.probe.messages["/apc/zmp"]
                   if stamp_to_ns(m.header.stamp) == k)
        assert zmp.x == pytest.approx(0.001 * (j + 1), abs=1e-12), (j, zmp)
        k += MS
    status = sim.wait_diagnostics(lambda d: True)
    assert status is not None and int(status[2]["stale_wrench"]) == stale_before, status
    assert int(status[2]["superseded_states"]) == 0


def test_states_without_their_wrench_for_a_whole_period_raise_a_warn(fake_sim):
    """Answered from the last wrench (counted as stale) and, once that is more than a tenth of
    a period's states, a WARN; it clears when the wrench comes with its states again."""
    sim, _ = fake_sim
    t = 4000 * MS
    sim.step(t)
    start = len(sim.diagnostics())
    deadline = time.monotonic() + 10.0
    stale_warn = None
    while stale_warn is None and time.monotonic() < deadline:
        t += MS
        assert_safe(sim.step(t, wrench=None))
        stale_warn = next((d for d in sim.diagnostics()[start:]
                           if "foot wrench stale on" in d[1]), None)  # fmt: skip
    assert stale_warn is not None, sim.diagnostics()[-2:]
    assert stale_warn[0] == 1 and int(stale_warn[2]["stale_wrench"]) >= 10
    status, _ = sim.feed_until(t + MS, lambda d: "stale" not in d[1])
    assert status is not None and healthy(status), sim.diagnostics()[-2:]


def test_a_fall_latches_damping_until_time_jumps_back(fake_sim):
    sim, ctrl = fake_sim
    core = ApcController(ControllerConfig())
    t0 = 2000 * MS
    v = np.array([0.5, -1.0, 2.0, -3.0, 60.0])  # damping of the last joint saturates
    for k in range(5):
        sim.step(t0 + k * MS, Q0, v)
    # The foot tilts past fall_tilt_deg (15 deg): from the next state on, damping torque only.
    k = t0 + 5 * MS
    sim.wrench(k)
    sim.pose(k, tilt_deg=30.0)
    sim.state(k, Q0, v)
    assert sim.wait_answer(k) is not None
    for j in range(6, 12):
        got = efforts(sim.step(t0 + j * MS, Q0, v, tilt_deg=30.0))
        np.testing.assert_allclose(got, np.clip(-FALL_DAMPING * v, -LIMIT, LIMIT), atol=1e-12)
    status = sim.wait_diagnostics(lambda d: d[0] == 2)
    assert status is not None and "fallen" in status[1], sim.diagnostics()[-1:]
    assert int(status[2]["falls"]) == 1

    # A late (out-of-order) state is no reset: the latch holds, even with a flat pose.
    last = t0 + 11 * MS
    sim.state(last - 3 * MS, Q0, v)
    got = efforts(sim.step(last + MS, Q0, v))
    np.testing.assert_allclose(got, np.clip(-FALL_DAMPING * v, -LIMIT, LIMIT), atol=1e-12)

    # The sim is reset (time back to 0, foot flat): normal control again.
    got = efforts(sim.step(0, Q0))
    np.testing.assert_array_equal(got, expected_tau(core, 0, Q0))
    status, _ = sim.feed_until(MS, lambda d: d[2]["fallen"] == "false")
    assert status is not None and healthy(status), sim.diagnostics()[-1:]
    assert int(status[2]["falls"]) == 1 and int(status[2]["time_jumps"]) == 1
    assert ctrl.alive()


def test_a_lagging_controller_answers_the_newest_state_not_a_backlog(fake_sim):
    """A burst of states (a realtime sim outrunning the node) is not worked through one by one:
    the node acts on the newest, so its answers stay fresh."""
    sim, ctrl = fake_sim
    t0 = 3000 * MS
    sim.step(t0)
    n = 400
    before = sim.n_answers
    # The node is stopped (SIGSTOP) while the burst is published, so that the burst outruns it
    # whatever the speeds and the load: once resumed, a node with a backlog would work through
    # all 400, one keeping the newest sample answers a few.
    joints = tuple(JOINTS)
    burst = [joint_state_cdr(t0 + k * MS, joints, Q0, np.zeros(5), np.zeros(5))
             for k in range(1, n + 1)]
    os.kill(ctrl.proc.pid, signal.SIGSTOP)
    try:
        sim.wrench(t0 + n * MS)
        sim.pose(t0 + n * MS)
        for data in burst:
            sim.pub_state.publish(data)
        sim.probe.spin_until(lambda: False, 0.2)  # out of our writer, into its reader's queue
    finally:
        os.kill(ctrl.proc.pid, signal.SIGCONT)
    newest = sim.wait_answer(t0 + n * MS, timeout=10.0)
    assert newest is not None, ctrl.output()[-2000:]
    sim.probe.spin_until(lambda: False, 0.2)
    answered = sim.n_answers - before
    print(f"burst: {answered} of {n} states answered")
    assert answered < n // 2, f"{answered} of {n} states of the burst answered: a backlog"
    assert ctrl.alive()


def _random_state(rng: np.random.Generator, stamp: int) -> JointState:
    """A JointState that is malformed in some random way (or, sometimes, by chance valid)."""
    specials = [math.nan, math.inf, -math.inf, 1e300, -1e300, 1e9, 0.0]
    pool = [*JOINTS, "elbow", "", "knee "]

    def values(n: int) -> list[float]:
        return [float(rng.choice(specials)) if rng.random() < 0.3 else float(rng.normal())
                for _ in range(n)]  # fmt: skip

    kind = rng.random()
    if kind < 0.3:  # right names, random lengths and values
        names = list(JOINTS)
        rng.shuffle(names)
    elif kind < 0.6:  # random names
        names = [str(rng.choice(pool)) for _ in range(int(rng.integers(0, 8)))]
    else:  # right names and lengths, some bad values
        names = list(JOINTS)
    n = len(names)
    lengths = [n, n, n] if kind >= 0.6 else [int(rng.integers(0, 8)) for _ in range(3)]
    msg = JointState(name=names)
    ns_to_stamp(stamp, msg.header.stamp)
    msg.position, msg.velocity, msg.effort = (values(m) for m in lengths)
    return msg


def _paced(sim: FakeSim, first: int, n: int = 1000) -> int:
    """Publish ``n`` steps at 1 kHz (wall clock) from stamp ``first``; how many were answered."""
    start = time.monotonic()
    for k in range(n):
        delay = start + k * 1e-3 - time.monotonic()
        if delay > 0:  # sleep, not spin: the answers wait in the probe's deep queue
            time.sleep(delay)
        sim.wrench(first + k * MS)
        sim.pose(first + k * MS)
        sim.state(first + k * MS)
    assert sim.wait_answer(first + (n - 1) * MS) is not None, "the newest state not answered"
    return sum(1 for s in sim.answers if first <= s < first + n * MS)


def test_fuzzed_states_never_stop_the_node_and_every_answer_is_safe(fake_sim):
    sim, ctrl = fake_sim
    rng = np.random.default_rng(11)
    t = 5000 * MS
    sim.step(t)
    before = _paced(sim, t + MS)
    t += 1001 * MS
    sim.step(t)
    rejected = 0
    n_fuzz = 1000
    for _ in range(n_fuzz):
        # A fuzzed state near the last stamp (same, older or newer), then a valid one after it.
        stamp = t + int(rng.integers(-3, 3)) * MS
        bad = _random_state(rng, stamp)
        try:
            joint_state_to_arrays(bad, JOINTS)
        except ConversionError:
            rejected += 1
        if rng.random() < 0.2:  # garbage wrench and pose on the way
            sim.wrench(stamp, rng.choice([math.nan, math.inf, 1e300, 1.0], size=6))
            sim.pose(stamp, quat=rng.choice([math.nan, math.inf, 0.0, 7.0], size=4))  # no rotation
        sim.pub_state.publish(bad)
        # The node keeps only the newest state: give it time to take this one first.
        sim.probe.spin_until(lambda: False, 0.003)
        t = max(t, stamp) + MS
        assert_safe(sim.step(t))
    for answers in sim.answers.values():
        for msg in answers:
            assert_safe(msg)
    assert ctrl.alive()
    status = sim.wait_diagnostics(lambda d: True)
    assert status is not None
    # Each malformed state is counted unless the next one overwrote it before it was taken.
    seen = int(status[2]["rejected_states"])
    print(f"fuzz: {seen} of {rejected} malformed states seen and rejected")
    assert 0.5 * rejected <= seen <= rejected, (rejected, status)
    assert status[2]["fallen"] == "false", status  # garbage poses latch nothing

    # Still at rate: 1 s of states at 1 kHz, answered throughout and up to the newest. How many
    # of them the node manages depends on the load of the machine (it answers the newest state
    # and skips the rest): 150-650 on two shared cores, before as after the fuzz.
    after = _paced(sim, t + MS)
    print(f"at 1 kHz: {before} of 1000 states answered before the fuzz, {after} after")
    assert after >= 50, (before, after)
    stamps = sorted(s for s in sim.answers if s > t)
    assert max(np.diff(stamps)) <= 200 * MS, "the node stalled for more than 0.2 s"
    assert ctrl.alive()


def test_a_controller_on_the_ankle_sensor_without_it_answers_safely_and_names_the_fix(
        ros_env, domain_id, tmp_path):
    """``zmp_source: ankle_sensor`` with nothing on /foot/ankle_wrench (the sim publishes it only
    with ``publish_ankle_wrench``): every state is still answered with a safe command, counted
    as stale, and the WARN on /diagnostics (and the log, once) says which sim parameter fixes
    it."""
    ctrl = start_controller(ros_env, tmp_path, "zmp_source:=ankle_sensor")
    probe = TopicProbe(domain_id)
    sim = FakeSim(probe)
    try:
        assert probe.spin_until(
            lambda: sim.pub_state.get_subscription_count() >= 1
            and probe.node.count_subscribers("/foot/ankle_wrench") >= 1
            and probe.node.count_publishers("/joint_commands") >= 1, 20.0), ctrl.output()[-3000:]
        fix = "start apc_sim with publish_ankle_wrench:=true"
        t = 1000 * MS
        # The first state waits for its wrench (5 s at start-up), then states go unheld.
        assert_safe(sim.step(t, wrench=None))
        status, t = None, t + MS
        deadline = time.monotonic() + 10.0
        while status is None and time.monotonic() < deadline:
            assert_safe(sim.step(t, wrench=None))
            t += MS
            status = next((d for d in sim.diagnostics() if fix in d[1]), None)
        assert status is not None, sim.diagnostics()[-2:]
        assert status[0] == 1 and "foot wrench stale" in status[1], status
    finally:
        probe.close()
        code = ctrl.stop()
    out = ctrl.log_path.read_text(errors="replace")
    assert out.count(fix) == 1, out[-3000:]  # logged once, however long it lasts
    assert "Traceback" not in out and code in (0, -2, 130), out[-3000:]


def test_inputs_that_a_publisher_never_reaches_are_moved_and_then_answered(
        ros_env, domain_id, tmp_path):
    """/joint_states has a publisher that sends nothing, as a running sim looks to a controller
    restarted deaf by Fast DDS (README's reliability table): after ``input_reconnect_after`` the
    node takes its inputs through a new participant, says so once in the log and on /diagnostics
    (WARN, ``input_reconnects`` 1), and answers the states that come then with exactly what
    the core computes from them and their wrench."""
    ctrl = start_controller(ros_env, tmp_path, "input_reconnect_after:=0.5")
    probe = TopicProbe(domain_id)
    sim = FakeSim(probe)
    try:
        assert sim.connected(), ctrl.output()[-3000:]
        moved = sim.wait_diagnostics(lambda d: d[2].get("input_reconnects") == "1", 10.0)
        assert moved is not None, (sim.diagnostics()[-2:], ctrl.output()[-2000:])
        level, message, _ = moved
        assert level == 1 and "inputs moved to a new DDS participant" in message, moved
        # The node's own subscriptions are gone; the new ones (hidden node) match this sim.
        assert sim.connected(), ctrl.output()[-3000:]
        core = ApcController(ControllerConfig())
        t = 1000 * MS
        for k in range(20):
            answer = sim.step(t + k * MS)
            np.testing.assert_allclose(efforts(answer), expected_tau(core, t + k * MS),
                                       rtol=0, atol=1e-12)
        later = sim.wait_diagnostics(lambda d: True, 4.0)
        assert later is not None and later[2]["input_reconnects"] == "1", later
        assert later[2]["stale_wrench"] == "0", later  # every state had its own wrench
    finally:
        probe.close()
        code = ctrl.stop()
    out = ctrl.log_path.read_text(errors="replace")
    assert out.count("inputs taken through a new DDS participant") == 1, out[-3000:]
    assert "Traceback" not in out and code in (0, -2, 130), out[-3000:]
