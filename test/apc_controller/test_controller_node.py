"""The controller node between real processes: sim + controller in lockstep on a private domain."""

import math

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_process import NodeProcess, TopicProbe, cpu_latency_in_force
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool

pytestmark = pytest.mark.ros

DEEP = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _sim_time(probe: TopicProbe) -> float:
    clocks = probe.messages["/clock"]
    return clocks[-1].clock.sec + clocks[-1].clock.nanosec * 1e-9 if clocks else 0.0


def _wrench_ready(probe: TopicProbe) -> bool:
    """The controller says (/apc/ready, latched, on change) that it answered the last state
    with that state's foot wrench."""
    ready = probe.messages["/apc/ready"]
    return bool(ready) and ready[-1].data


@pytest.fixture
def sim_and_controller(ros_env, domain_id, tmp_path):
    import sys

    sim = NodeProcess([sys.executable, "-m", "sim_bridge.sim_node", "--ros-args",
                       "-p", "start_paused:=true"], ros_env, tmp_path, "sim")
    ctrl = NodeProcess(
        [sys.executable, "-m", "apc_controller.controller_node", "--ros-args",
         "-p", "use_sim_time:=true"],
        ros_env, tmp_path, "controller",
    )
    probe = TopicProbe(domain_id)
    yield sim, ctrl, probe
    probe.close()
    ctrl.stop()
    sim.stop()


def test_lockstep_two_seconds_every_state_answered_upright_zmp_inside(sim_and_controller):
    sim, ctrl, probe = sim_and_controller
    for topic, kind in [("/joint_states", JointState), ("/joint_commands", JointState),
                        ("/apc/zmp", PointStamped), ("/apc/active", Bool),
                        ("/sim/foot_pose", PoseStamped)]:
        probe.subscribe(topic, kind, DEEP)
    probe.subscribe("/clock", Clock, 10)
    probe.subscribe("/diagnostics", DiagnosticArray, 100)
    probe.subscribe("/apc/ready", Bool, LATCHED)
    # Start stepping only once this probe and the controller are connected: nothing is missed.
    # (The paused sim re-sends state 0 and the controller answers it: an answer here proves the
    # controller -> probe data path is matched, which the graph alone does not.)
    connected = probe.spin_until(
        lambda: probe.node.count_publishers("/joint_commands") >= 1
        and probe.node.count_subscribers("/joint_states") >= 2
        and len(probe.messages["/joint_commands"]) >= 1
        # The wrench topic matches on its own: without it the first steps have no measured ZMP.
        and _wrench_ready(probe), timeout=30.0)
    assert connected, ctrl.output()[-2000:]
    response = probe.call(SetBool, "/sim/set_pause", SetBool.Request(data=False))
    assert response is not None and response.success
    reached = probe.spin_until(lambda: _sim_time(probe) >= 2.0, timeout=90.0)
    assert reached, f"sim time {_sim_time(probe)}\n{sim.output()[-2000:]}\n{ctrl.output()[-2000:]}"
    assert sim.alive() and ctrl.alive()

    states = {_stamp(m) for m in probe.messages["/joint_states"]}
    # Pause and drain what is in flight (the probe may lag a fast loop), then every state up to
    # the last command must be answered.
    probe.call(SetBool, "/sim/set_pause", SetBool.Request(data=True))
    seen = -1
    while seen != len(probe.messages["/joint_commands"]):
        seen = len(probe.messages["/joint_commands"])
        probe.spin_until(lambda: False, timeout=0.3)
    commands = [_stamp(m) for m in probe.messages["/joint_commands"]]
    assert len(commands) >= 1900
    stepped = [c for c in commands if c > 0]  # state 0 is re-sent and re-answered until step 0
    assert len(set(stepped)) == len(stepped), "a state was answered twice"
    answered = {s for s in states if s <= max(commands)}
    assert answered <= set(commands), f"{len(answered - set(commands))} states unanswered"
    # In lockstep each command lets the sim take exactly one step of 1 ms.
    steps = sorted(set(commands))
    assert all(b - a == 1_000_000 for a, b in zip(steps, steps[1:], strict=False))

    # Upright: the foot stays flat (tilt from the sole's orientation).
    tilts = [2 * math.degrees(math.asin(min(1.0, math.hypot(m.pose.orientation.x,
                                                            m.pose.orientation.y))))
             for m in probe.messages["/sim/foot_pose"]]
    assert max(tilts) < 1.0
    # The measured ZMP stays inside the paper's support polygon (after the first contact step).
    zmps = [m.point for m in probe.messages["/apc/zmp"] if _stamp(m) >= 10_000_000]
    assert zmps and all(-0.05 <= p.x <= 0.10 and -0.05 <= p.y <= 0.05 for p in zmps)
    assert not any(m.data for m in probe.messages["/apc/active"])  # no push, no projection
    # What explains the answers comes for the first state of each explain_period (0.01 s by
    # default), every state being answered in lockstep: steps 10, 20, ... each once after
    # state 0 (whose explanation can come before this probe's reader matched, or twice: it is
    # explained again when state 0 is answered afresh once its wrench came), and /apc/active
    # (no stamp) once with each.
    explained = [s for s in map(_stamp, probe.messages["/apc/zmp"]) if s > 0]
    assert explained == list(range(10_000_000, max(commands) + 1, 10_000_000)), explained[:12]
    assert len(explained) <= len(probe.messages["/apc/active"]) <= len(explained) + 2
    # /apc/ready: false at start-up, true once state 0 had its wrench, and it stayed so (sent on
    # change only: no second message while every state has its own wrench).
    assert [m.data for m in probe.messages["/apc/ready"]] in ([False, True], [True])

    # Its timing figures say what they time: the answer (state taken -> command published)
    # contains the step (compute), in every 1 s window that stepped.
    windows = [{kv.key: kv.value for kv in status.values}
               for array in probe.messages["/diagnostics"] for status in array.status
               if status.name == "apc_controller"]
    stepped = [w for w in windows if int(w["steps_last_period"]) > 0]
    assert stepped, windows
    for w in stepped:
        assert 0 < float(w["step_p50_us"]) <= float(w["answer_p50_us"]), w


def test_the_controller_holds_its_wakeup_latency_request_while_it_runs(ros_env, tmp_path):
    """``cpu_wakeup_latency`` (0 by default, both modes: the controller's wake-up is every
    round trip's), released when the process ends; -1 asks for nothing."""
    import sys

    before = cpu_latency_in_force()
    if before is None:
        pytest.skip("/dev/cpu_dma_latency not readable and writable here")
    if before == 0:
        pytest.skip("another process holds a 0 µs request: nothing to tell apart")
    command = [sys.executable, "-m", "apc_controller.controller_node", "--ros-args"]
    with NodeProcess(command, ros_env, tmp_path, "controller") as ctrl:
        assert ctrl.wait_for_output("mode=apc"), ctrl.output()
        assert cpu_latency_in_force() == 0
    assert cpu_latency_in_force() == before
    with NodeProcess([*command, "-p", "cpu_wakeup_latency:=-1"], ros_env, tmp_path,
                     "controller_off") as ctrl:  # fmt: skip
        assert ctrl.wait_for_output("mode=apc"), ctrl.output()
        assert cpu_latency_in_force() == before
