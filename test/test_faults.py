"""Faults across real processes (issue 7): what the system does when a part fails.

- a controller killed mid-run, in lockstep and in realtime, then restarted;
- a sim reset mid-run (no torque spike after it);
- the robot falling (sim, controller and report all say so);
- diagnostics at 1 Hz: OK when healthy, WARN/ERROR under each fault;
- fuzzed push requests through apc_disturbance's parameters and services.

The processes are the real executables (`NodeProcess`); a `TopicProbe` in the test watches the
topics. Everything waits on topics with bounded timeouts.
"""

from __future__ import annotations

import itertools
import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_process import NodeProcess, TopicProbe, console_script
from rosgraph_msgs.msg import Clock
from scenario_files import short_scenario
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from apc_controller.bringup import NODE_MODULES
from msg_tools.bag import BagReader
from msg_tools.conversions import stamp_to_ns
from msg_tools.waiter import SubscriptionWaiter

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]
MS = 1_000_000
LIMIT = 2.0  # [N·m] effort limit of every joint
DEEP = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)

STATUS = {"sim": "sim: simulator", "controller": "apc_controller",
          "disturbance": "disturbance: pushes"}


def start(name: str, env: dict[str, str], log_dir: Path, tag: str = "",
          **params: Any) -> NodeProcess:
    """One node as a process, with ``-p name:=value`` for each parameter."""
    args = [sys.executable, "-m", NODE_MODULES[name], "--ros-args"]
    for key, value in params.items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        args += ["-p", f"{key}:={text}"]
    return NodeProcess(args, env, log_dir, name + tag)


class Watch:
    """The probe plus what it saw: states and commands by stamp, diagnostics with arrival time."""

    def __init__(self, probe: TopicProbe) -> None:
        self.probe = probe
        self.states: list[JointState] = []
        self.commands: list[tuple[float, JointState]] = []  # (arrival [s, monotonic], msg)
        self.diags: list[tuple[float, str, int, str, dict[str, str]]] = []
        node = probe.node
        node.create_subscription(JointState, "/joint_states", self.states.append, DEEP)
        node.create_subscription(
            JointState, "/joint_commands",
            lambda m: self.commands.append((time.monotonic(), m)), DEEP)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)
        probe.subscribe("/clock", Clock, 10)
        self._waiter: SubscriptionWaiter | None = None

    def _on_diag(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        for s in msg.status:
            level = s.level if isinstance(s.level, int) else s.level[0]
            self.diags.append((now, s.name, level, s.message,
                               {kv.key: kv.value for kv in s.values}))

    def sim_time(self) -> float:
        clocks = self.probe.messages["/clock"]
        return stamp_to_ns(clocks[-1].clock) * 1e-9 if clocks else 0.0

    def spin_until(self, condition: Any, timeout: float) -> bool:
        """Serve the subscriptions until ``condition()`` or ``timeout`` [s]. Every queued message
        is taken at each wake-up (`msg_tools.waiter.SubscriptionWaiter`): an executor turn per
        message would fall behind 1 kHz streams, and what the probe sees would lag the system."""
        if self._waiter is None:
            self._waiter = SubscriptionWaiter(self.probe.context,
                                              list(self.probe.node.subscriptions))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            self._waiter.wait(10 * MS)
        return bool(condition())

    def only_diagnostics(self) -> None:
        """Stop taking the 1 kHz topics (their evidence is in): a probe that lags on 3 kHz of
        messages while the sim and the controller hold both cores at real-time priority
        misses the sim's 1 Hz status for seconds (seen: none for 5 s after a sim reset, while
        this probe took states and commands; DDS holds a writer's later samples back from a
        reader that lost one until the repair, which a port kept full keeps failing)."""
        node = self.probe.node
        for sub in list(node.subscriptions):
            if sub.topic_name != "/diagnostics":
                node.destroy_subscription(sub)
        self._waiter = None

    def drain(self) -> None:
        """Take what has arrived, so that the last state seen is the sim's current one."""
        self.spin_until(lambda: False, 0.05)

    def status(self, node: str, condition: Any = None, since: float = 0.0,
               timeout: float = 5.0) -> tuple | None:
        """The first status of ``node`` that arrived after ``since`` [monotonic] and satisfies
        ``condition(level, message, values)``, waiting up to ``timeout``."""
        name = STATUS[node]

        def find() -> tuple | None:
            for d in self.diags:
                if d[0] > since and d[1] == name and (condition is None or condition(*d[2:])):
                    return d
            return None

        self.spin_until(lambda: find() is not None, timeout)
        return find()

    def story(self) -> str:
        """What the probe knows, for a failure message: matched endpoints, the last state and
        command, the newest status of each node."""
        node = self.probe.node
        last = {}
        for d in self.diags:
            last[d[1]] = d
        newest = [f"{d[1]}: level {d[2]} {d[3]!r} {d[4]}" for d in last.values()]
        state = stamp_to_ns(self.states[-1].header.stamp) if self.states else None
        command = stamp_to_ns(self.commands[-1][1].header.stamp) if self.commands else None
        return (f"/joint_commands publishers {node.count_publishers('/joint_commands')}, "
                f"/joint_states subscribers {node.count_subscribers('/joint_states')}, "
                f"{len(self.states)} states (last {state}), {len(self.commands)} commands "
                f"(last {command}); newest statuses: " + "; ".join(newest))

    def connected(self, timeout: float = 30.0) -> bool:
        """The controller is up, this probe gets its answers (to the re-sent state 0) and the
        controller has the foot wrench too (each topic matches on its own)."""
        node = self.probe.node
        start = time.monotonic()
        if not self.spin_until(
                lambda: node.count_subscribers("/joint_states") >= 2 and self.commands, timeout):
            return False
        left = timeout - (time.monotonic() - start)
        return self.status("controller", lambda level, message, values:
                           values.get("wrench_ready") == "true", timeout=max(left, 0.0)) is not None

    def unpause(self) -> None:
        response = self.probe.call(SetBool, "/sim/set_pause", SetBool.Request(data=False))
        assert response is not None and response.success


def healthy_controller(level: int, message: str, values: dict) -> bool:
    """OK, or only the step-time WARN (p99 > 500 us: the load of a shared machine)."""
    return level == 0 or (level == 1 and message.startswith("step p99"))


def efforts(msg: JointState) -> np.ndarray:
    return np.asarray(msg.effort)


def assert_valid_commands(commands: list[JointState]) -> None:
    assert commands
    for m in commands:
        tau = efforts(m)
        assert tau.shape == (5,) and np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= LIMIT)


def assert_one_command_publisher(w: Watch) -> None:
    """The controller under test is the only one on this domain (a SIGKILLed one stays in the
    graph until its DDS lease expires, so this is checked before the kill)."""
    pubs = w.probe.node.get_publishers_info_by_topic("/joint_commands")
    assert len(pubs) == 1, [(p.node_name, p.node_namespace) for p in pubs]


def set_command_timeout(probe: TopicProbe, seconds: float) -> None:
    """The sim's ``command_timeout`` [s], set at run time (it applies from the next step)."""
    param = ParameterMsg(name="command_timeout", value=ParameterValue(
        type=ParameterType.PARAMETER_DOUBLE, double_value=seconds))
    result = probe.call(SetParameters, "/sim/set_parameters",
                        SetParameters.Request(parameters=[param]))
    assert result is not None and result.results[0].successful, result


@pytest.fixture
def procs():
    """Processes started by a test; stopped (SIGINT) at the end, in reverse order."""
    started: list[NodeProcess] = []
    yield started
    for p in reversed(started):
        p.stop()


# -- lockstep: diagnostics, sim reset, controller killed and restarted, sim gone and restarted --


def test_lockstep_faults_reset_controller_killed_and_restarted_sim_gone_and_restarted(
    ros_env, domain_id, tmp_path, procs
):
    # A command_timeout no stall of a loaded machine reaches while the nodes are healthy (one
    # over 0.1 s, a lost shared-memory sample repaired on the writer's next 100 ms heartbeat,
    # made the sim miss a step here once, with one core busy): 0.1 s only once the controller
    # is killed, to count the misses quickly.
    sim = start("sim", ros_env, tmp_path, start_paused=True, command_timeout=2.0)
    procs.append(sim)
    dist = start("disturbance", ros_env, tmp_path)
    procs.append(dist)
    ctrl = start("controller", ros_env, tmp_path, use_sim_time=True, state_timeout=0.3)
    procs.append(ctrl)
    with TopicProbe(domain_id, "fault_probe") as probe:
        w = Watch(probe)
        assert w.connected(), ctrl.output()[-2000:]
        w.unpause()

        # Healthy: each node says OK at 1 Hz (counted once this probe hears all three).
        for node in ("sim", "controller", "disturbance"):
            assert w.status(node, timeout=10.0) is not None, f"no status from {node}"
        t0 = time.monotonic()
        assert w.spin_until(lambda: time.monotonic() - t0 > 3.2, 5.0) is not None
        for node in ("sim", "controller", "disturbance"):
            seen = [d for d in w.diags if d[1] == STATUS[node] and d[0] > t0]
            assert 2 <= len(seen) <= 4, (
                f"{node}: {len(seen)} statuses in 3.2 s: "
                f"{[(round(d[0] - t0, 2), d[2], d[3]) for d in w.diags if d[1] == STATUS[node]]}")
            for d in seen:
                ok = healthy_controller(*d[2:]) if node == "controller" else d[2] == 0
                assert ok, f"{node} not OK while healthy: {d[2:4]}"

        # Sim reset mid-run: time back to 0; the controller resets and the torques of the
        # first steps are those of a fresh run, no spike.
        first = {}
        for _, m in w.commands:
            first.setdefault(stamp_to_ns(m.header.stamp), efforts(m))
        assert all(k * MS in first for k in range(100)), "the start of the run was not seen"
        fresh = np.array([first[k * MS] for k in range(100)])
        n_before = len(w.commands)
        reset = probe.call(Trigger, "/sim/reset", Trigger.Request())
        assert reset is not None and reset.success, reset
        w.unpause()  # start_paused: the sim comes back from a reset paused
        after: dict[int, np.ndarray] = {}

        def restarted() -> bool:
            after.clear()
            for _, m in w.commands[n_before:]:
                after.setdefault(stamp_to_ns(m.header.stamp), efforts(m))
            return all(k * MS in after for k in range(100))

        assert w.spin_until(restarted, 20.0), sorted(after)[:5]
        again = np.array([after[k * MS] for k in range(100)])
        print(f"after the reset: max |tau| {np.abs(again).max():.4f} N·m over the first 100 steps "
              f"(fresh run {np.abs(fresh).max():.4f}); max difference "
              f"{np.abs(again - fresh).max():.2e}")
        assert np.abs(again).max() <= np.abs(fresh).max() * 1.05 + 1e-3, "torque spike"
        np.testing.assert_allclose(again, fresh, atol=0.05)
        status = w.status("controller", lambda lv, msg, v: int(v["time_jumps"]) >= 1)
        assert status is not None and int(status[4]["time_jumps"]) == 1, status

        # Controller killed: the sim waits command_timeout (0.1 s) per step, then steps with
        # zero torque; it says so (ERROR, misses counted) and keeps publishing.
        set_command_timeout(probe, 0.1)
        assert_one_command_publisher(w)
        killed_at = time.monotonic()
        ctrl.stop(signal.SIGKILL)
        status = w.status("sim", lambda lv, msg, v: "command timeout" in msg and "missed" in msg,
                          since=killed_at)
        assert status is not None, w.diags[-3:]
        level, message, values = status[2:]
        assert level == 2 and "lockstep commands missed" in message, message
        assert values["timeout_active"] == "true" and int(values["commands_missed"]) > 0
        # From now on, one step per command_timeout, each with zero torque.
        w.drain()
        n_states, k1, t1 = len(w.states), stamp_to_ns(w.states[-1].header.stamp), time.monotonic()
        w.spin_until(lambda: False, 1.0)
        w.drain()
        k2, t2 = stamp_to_ns(w.states[-1].header.stamp), time.monotonic()
        rate = (k2 - k1) / MS / (t2 - t1)
        assert 3.0 <= rate <= 12.0, f"{rate:.1f} steps/s without a controller (expected ~10)"
        late = w.states[n_states:]
        assert late and all(not np.any(efforts(m)) for m in late), "timeout torque is not zero"

        # Restarted: the loop picks up at full speed, every new state answered, valid torques
        # (with a longer command_timeout from now on: a stall of this loaded machine over 0.1 s
        # would otherwise let the sim step past a state before its answer).
        set_command_timeout(probe, 2.0)
        n_cmd = len(w.commands)
        ctrl2 = start("controller", ros_env, tmp_path, tag="2", use_sim_time=True,
                      state_timeout=0.3)
        procs.append(ctrl2)
        assert w.spin_until(lambda: len(w.commands) - n_cmd >= 300, 30.0), \
            f"{w.story()}\n{ctrl2.output()[-2000:]}"
        new = [m for _, m in w.commands[n_cmd:]]
        assert_valid_commands(new)
        stamps = sorted({stamp_to_ns(m.header.stamp) for m in new})
        assert stamps == list(range(stamps[0], stamps[-1] + MS, MS)), "lockstep resumed with holes"
        since = time.monotonic()
        status = w.status("sim", lambda lv, msg, v: lv == 0, since=since)
        assert status is not None, [d[2:4] for d in w.diags if d[1] == STATUS["sim"]][-3:]
        assert status[4]["fallen"] == "false"

        # The sim goes away: the disturbance node and the controller say so.
        gone = time.monotonic()
        sim.stop()
        status = w.status("disturbance", lambda lv, msg, v: lv == 1, since=gone + 1.0)
        assert status is not None and "no simulator running" in status[3], w.diags[-3:]
        status = w.status("controller", lambda lv, msg, v: "no state" in msg, since=gone)
        assert status is not None and status[2] == 1, status

        # A new sim (restart): time starts again at 0; the controller resets on the jump and
        # drives it, the disturbance node sees the restart.
        n_cmd = len(w.commands)
        sim2 = start("sim", ros_env, tmp_path, tag="2", command_timeout=0.1)
        procs.append(sim2)
        assert w.spin_until(lambda: sum(stamp_to_ns(m.header.stamp) < 100 * MS
                                        for _, m in w.commands[n_cmd:]) >= 100, 30.0), (
            sim2.output()[-2000:])
        assert_valid_commands([m for _, m in w.commands[n_cmd:]])
        status = w.status("controller", lambda lv, msg, v: int(v["time_jumps"]) >= 1,
                          since=time.monotonic())
        assert status is not None, w.diags[-2:]
        # The disturbance node sees the new sim running again.
        status = w.status("disturbance", lambda lv, msg, v: v["sim_running"] == "true",
                          since=time.monotonic(), timeout=15.0)
        assert status is not None, [d[2:] for d in w.diags[-3:]]
        assert dist.alive() and ctrl2.alive() and sim2.alive()


# -- realtime: controller killed, damping after the timeout, restarted ---------------------------


def test_realtime_controller_killed_gets_damping_after_the_timeout_then_restarted(
    ros_env, domain_id, tmp_path, procs
):
    damping = 0.5  # [N·m·s/rad]
    sim = start("sim", ros_env, tmp_path, mode="realtime", start_paused=True,
                command_timeout=0.2, timeout_torque="damping", damping=damping)
    procs.append(sim)
    ctrl = start("controller", ros_env, tmp_path, use_sim_time=True)
    procs.append(ctrl)
    with TopicProbe(domain_id, "fault_probe") as probe:
        w = Watch(probe)
        assert w.connected(), ctrl.output()[-2000:]
        w.unpause()
        assert w.spin_until(lambda: w.sim_time() > 0.5, 20.0), sim.output()[-2000:]
        assert_valid_commands([m for _, m in w.commands])

        w.drain()
        killed_at = time.monotonic()
        t_kill = w.sim_time()
        assert_one_command_publisher(w)
        ctrl.stop(signal.SIGKILL)
        # The sim keeps stepping on the wall clock; 0.2 s after the last command, damping.
        assert w.spin_until(lambda: w.sim_time() > t_kill + 0.8, 10.0), "the sim stopped"
        seen_rate = (w.sim_time() - t_kill) / (time.monotonic() - killed_at)

        def rtf_without_controller() -> float | None:
            """The sim's own real-time factor over its first 1 s diagnostics window that had
            no command at all (its commands_received unchanged from the window before).

            Not the pace at which this probe sees /clock: a probe short of CPU digests its 1 kHz
            subscriptions late (seen with one core kept busy: 0.21 from the probe)."""
            sims = [d[4] for d in w.diags if d[0] > killed_at and d[1] == STATUS["sim"]]
            for prev, cur in itertools.pairwise(sims):
                if cur["commands_received"] == prev["commands_received"]:
                    return float(cur["real_time_factor"])
            return None

        assert w.spin_until(lambda: rtf_without_controller() is not None, 10.0), \
            [d[2:4] for d in w.diags if d[1] == STATUS["sim"]][-3:]
        rtf = rtf_without_controller()
        print(f"without a controller: the sim's real-time factor {rtf}, /clock seen by the probe "
              f"advancing at {seen_rate:.2f}")
        assert rtf is not None and rtf > 0.5, (
            f"the sim's real-time factor {rtf} without a controller (this probe saw its /clock "
            f"advance at {seen_rate:.2f})")
        by_stamp = {stamp_to_ns(m.header.stamp): m for m in w.states}

        def damping_of(k: int) -> np.ndarray | None:
            """The torque damping gives over step k-1 (-damping * v_{k-1}), None without k-1."""
            prev = by_stamp.get(k - MS)
            return None if prev is None else np.clip(-damping * np.asarray(prev.velocity),
                                                     -LIMIT, LIMIT)

        # Judged on the sim's own states, not on when this probe saw the kill (its /clock can
        # lag the sim): the first state with the damping torque (the effort of state k is the
        # torque applied over step k-1) comes after the kill, every later one has it too, and
        # the controller's last torque was held for at most the command timeout before it.
        stamps = sorted(by_stamp)
        damped = [k for k in stamps if (d := damping_of(k)) is not None
                  and np.allclose(efforts(by_stamp[k]), d, rtol=0, atol=1e-12)]
        assert damped, "no state with the damping torque"
        first = damped[0]
        assert first >= t_kill * 1e9, (first, t_kill)
        checked = 0
        for k in stamps:
            if k > first and (expected := damping_of(k)) is not None:
                np.testing.assert_allclose(efforts(by_stamp[k]), expected, rtol=0, atol=1e-12)
                checked += 1
        assert checked > 100, checked
        held = bytes(efforts(by_stamp[first - MS]))
        held_from = first - MS
        while held_from - MS in by_stamp and bytes(efforts(by_stamp[held_from - MS])) == held:
            held_from -= MS
        assert (first - held_from) * 1e-9 <= 0.2 + 0.05, f"held {(first - held_from) / 1e9} s"
        status = w.status("sim", lambda lv, msg, v: v["timeout_active"] == "true",
                          since=killed_at)
        assert status is not None, w.diags[-3:]
        assert status[2] == 2 and "command timeout: applying damping torque" in status[3]

        # Restarted: its commands are applied again, valid, and the timeout ends. On a robot
        # standing again (sim reset: time 0, paused): the fallen robot lies still by now, and
        # its torques would then be zero whoever computed them (the sim's damping -d*v or the
        # node's fall damping), so the states could not tell whose torque the sim applied.
        reset = w.probe.call(Trigger, "/sim/reset", Trigger.Request())
        assert reset is not None and reset.success, reset
        n_cmd, n_state = len(w.commands), len(w.states)
        ctrl2 = start("controller", ros_env, tmp_path, tag="2", use_sim_time=True)
        procs.append(ctrl2)
        w.unpause()
        assert w.spin_until(lambda: len(w.commands) - n_cmd >= 200, 30.0), \
            f"{w.story()}\n{ctrl2.output()[-2000:]}"
        # A restart can leave the new process deaf to the sim (Fast DDS shared memory after a
        # SIGKILL): the node then takes its inputs through a new participant (msg_tools.inputs).
        moved = [line for line in ctrl2.output().splitlines() if "new DDS participant" in line]
        print("restarted controller:", moved[0] if moved else "inputs not moved")

        def applied() -> list:
            """States since the reset whose applied torque is one the new node sent, holding the
            robot up (not zero); the sim's reader of the new node may match later than this
            probe's: under load, seconds later."""
            sent = {bytes(m.effort) for _, m in w.commands[n_cmd:]}
            return [m for m in w.states[n_state:]
                    if bytes(m.effort) in sent and np.abs(efforts(m)).max() > 0.1]

        w.spin_until(lambda: len(applied()) >= 50, 30.0)
        assert_valid_commands([m for _, m in w.commands[n_cmd:]])
        assert len(applied()) >= 50, f"only {len(applied())} states carry a command of the new node"
        # And the sim's own status says so.
        w.only_diagnostics()
        since = time.monotonic()
        status = w.status("sim", lambda lv, msg, v: v["timeout_active"] == "false", since=since)
        assert status is not None, "statuses received from 5 s before (arrival [s], node, " \
            "message, timeout_active, commands_received):\n" + "\n".join(
                f"{d[0] - since:+.2f} {d[1]}: {d[3]!r} {d[4].get('timeout_active')} "
                f"{d[4].get('commands_received')}" for d in w.diags if d[0] > since - 5.0)
        assert sim.alive() and ctrl2.alive()


# -- the robot falls --------------------------------------------------------------------------


def test_a_fall_is_reported_by_the_sim_the_controller_and_the_report(ros_env, domain_id,
                                                                     tmp_path):
    """A 30 N push knocks the robot over: the sim reports the fall, the controller latches to
    damping torques and says so, and apc_report marks the fall time."""
    scenario = short_scenario(
        tmp_path, start=0.2, force=(30.0, 0.0, 0.0), push_duration=0.2, name="knock",
        edit=lambda doc: doc["disturbance"]["ros__parameters"].update(max_force=40.0),
        file_name="knock.yaml")
    out = tmp_path / "run"
    result = subprocess.run(
        [console_script("apc_bringup"), str(scenario), "--output", str(out),
         "--domain-id", str(domain_id)],
        env=ros_env, capture_output=True, text=True, timeout=240,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "FELL" in result.stdout

    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["fell"] is True and metrics["fall_source"] == "sim", metrics
    t_fall = metrics["fall_time_s"]
    assert 0.2 < t_fall < 1.0, t_fall

    with BagReader(out / "bag") as reader:
        topics = reader.read(["/joint_states", "/joint_commands", "/diagnostics", "/sim/fall"])
    # One /sim/fall, stamped with the fall (what the report read).
    assert [stamp_to_ns(m.stamp) for _, m in topics["/sim/fall"]] == [round(t_fall * 1e9)]
    states = {stamp_to_ns(m.header.stamp): m for _, m in topics["/joint_states"]}
    commands = {stamp_to_ns(m.header.stamp): m for _, m in topics["/joint_commands"]}
    statuses = [s for _, a in topics["/diagnostics"] for s in a.status]
    sim_fell = [s for s in statuses if s.name == STATUS["sim"] and "fallen at t" in s.message]
    assert sim_fell and all(s.level == 2 for s in sim_fell)
    reported = {kv.key: kv.value for kv in sim_fell[0].values}
    assert float(reported["fall_time [s]"]) == pytest.approx(t_fall, abs=1e-3)
    ctrl_fell = [s for s in statuses if s.name == STATUS["controller"] and "fallen" in s.message]
    assert ctrl_fell and all(s.level == 2 for s in ctrl_fell)
    # From two steps after the fall on, the controller sends damping torques only.
    k_fall = round(t_fall * 1000) * MS
    after = [k for k in sorted(commands) if k >= k_fall + 2 * MS]
    assert len(after) > 100
    for k in after:
        v = np.asarray(states[k].velocity)
        np.testing.assert_allclose(np.asarray(commands[k].effort),
                                   np.clip(-0.05 * v, -LIMIT, LIMIT), rtol=0, atol=1e-12)
    # Before the push, motion was commanded (not damping).
    before = commands[100 * MS]
    assert not np.allclose(before.effort, -0.05 * np.asarray(states[100 * MS].velocity))


# -- fuzzed push requests through apc_disturbance ----------------------------------------------


def _random_parameters(rng: np.random.Generator, n: int) -> list[ParameterMsg]:
    names = ["push.link", "push.force", "push.offset", "push.duration", "push.delay",
             "max_force", "sim_timeout", "time_step", "schedule.names", "push.colour", "",
             "push..force", "urdf_path"]
    specials = [math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0, -1.0, 1e-9, 2.0, 4.0]
    strings = ["trunk", "waist", "foot", "", "nose", "trunk ", "\u00e9", "x" * 300]
    out = []
    for _ in range(n):
        value = ParameterValue()
        kind = int(rng.integers(0, 8))
        if kind == 0:
            value.type, value.bool_value = ParameterType.PARAMETER_BOOL, bool(rng.random() < 0.5)
        elif kind == 1:
            value.type = ParameterType.PARAMETER_INTEGER
            value.integer_value = int(rng.choice([0, -1, 3, 2**62]))
        elif kind == 2:
            value.type = ParameterType.PARAMETER_DOUBLE
            value.double_value = float(rng.choice(specials))
        elif kind == 3:
            value.type, value.string_value = (ParameterType.PARAMETER_STRING,
                                              str(rng.choice(strings)))
        elif kind in (4, 5):
            value.type = ParameterType.PARAMETER_DOUBLE_ARRAY
            value.double_array_value = [
                float(rng.choice(specials)) if rng.random() < 0.4 else float(rng.normal(0, 2))
                for _ in range(int(rng.integers(0, 6)))]
        elif kind == 6:
            value.type = ParameterType.PARAMETER_STRING_ARRAY
            value.string_array_value = [str(rng.choice(strings))
                                        for _ in range(int(rng.integers(0, 3)))]
        else:
            value.type = ParameterType.PARAMETER_NOT_SET
        out.append(ParameterMsg(name=str(rng.choice(names)), value=value))
    return out


def test_fuzzed_push_parameters_and_requests_never_stop_the_disturbance_node(
    ros_env, domain_id, tmp_path, procs
):
    # A paused sim: it re-sends /clock (so it counts as running) and holds the pushes it gets.
    sim = start("sim", ros_env, tmp_path, start_paused=True)
    procs.append(sim)
    dist = start("disturbance", ros_env, tmp_path)
    procs.append(dist)
    rng = np.random.default_rng(5)
    with TopicProbe(domain_id, "fault_probe") as probe:
        w = Watch(probe)
        client = probe.node.create_client(SetParameters, "/disturbance/set_parameters")
        assert probe.spin_until(client.service_is_ready, 30.0), dist.output()[-2000:]
        running = w.status("disturbance", lambda lv, msg, v: v["sim_running"] == "true",
                           timeout=20.0)
        assert running is not None, w.diags[-2:]
        first = probe.call(Trigger, "/disturbance/push", Trigger.Request())
        assert first is not None and first.success, first

        t0 = time.monotonic()
        attempts = accepted = pushed = 0
        for i in range(100):
            request = SetParameters.Request(parameters=_random_parameters(rng, 10))
            future = client.call_async(request)
            assert probe.spin_until(future.done, 10.0), f"no answer to set_parameters {i}"
            results = future.result().results
            assert len(results) == 10
            attempts += 10
            accepted += sum(r.successful for r in results)
            response = probe.call(Trigger, "/disturbance/push", Trigger.Request())
            assert response is not None, f"no answer to push {i}\n{dist.output()[-2000:]}"
            pushed += response.success
            if i % 5 == 4:
                assert probe.call(Trigger, "/disturbance/cancel", Trigger.Request()) is not None
        elapsed = time.monotonic() - t0
        print(f"disturbance fuzz: {attempts} parameter sets ({accepted} accepted), "
              f"{pushed + 1} of 101 pushes sent, in {elapsed:.1f} s")
        assert dist.alive() and sim.alive()
        # Diagnostics kept coming at 1 Hz through the fuzz.
        seen = [d for d in w.diags if d[1] == STATUS["disturbance"] and d[0] > t0]
        assert len(seen) >= int(elapsed) - 1, (len(seen), elapsed)

        # Every push the node sent was valid: the sim (which checks again) took them all.
        sent_status = w.status("disturbance", since=time.monotonic())
        assert sent_status is not None
        sent = int(sent_status[4]["pushes_sent"])
        assert sent == pushed + 1, (sent, pushed)
        sim_status = w.status("sim", lambda lv, msg, v: int(v["pushes_accepted"]) >= sent,
                              since=time.monotonic())
        assert sim_status is not None, [d[4].get("pushes_accepted") for d in w.diags[-4:]]
        assert int(sim_status[4]["pushes_accepted"]) == sent
        assert int(sim_status[4]["pushes_dropped"]) == 0

        # And it still works: valid parameters are taken, a push goes out.
        good = [ParameterMsg(name="push.link", value=ParameterValue(
                    type=ParameterType.PARAMETER_STRING, string_value="waist")),
                ParameterMsg(name="push.force", value=ParameterValue(
                    type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[0., 1., 0.])),
                ParameterMsg(name="sim_timeout", value=ParameterValue(
                    type=ParameterType.PARAMETER_DOUBLE, double_value=1.0)),
                ParameterMsg(name="max_force", value=ParameterValue(
                    type=ParameterType.PARAMETER_DOUBLE, double_value=10.0)),
                ParameterMsg(name="push.duration", value=ParameterValue(
                    type=ParameterType.PARAMETER_DOUBLE, double_value=0.1)),
                ParameterMsg(name="push.delay", value=ParameterValue(
                    type=ParameterType.PARAMETER_DOUBLE, double_value=0.0))]
        future = client.call_async(SetParameters.Request(parameters=good))
        assert probe.spin_until(future.done, 10.0)
        assert all(r.successful for r in future.result().results), future.result().results
        assert probe.call(Trigger, "/disturbance/cancel", Trigger.Request()).success
        last = probe.call(Trigger, "/disturbance/push", Trigger.Request())
        assert last.success and "'waist' with [0.0, 1.0, 0.0] N" in last.message, last.message
        assert "Traceback" not in dist.output()
