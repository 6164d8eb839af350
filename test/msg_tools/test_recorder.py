"""apc_record as a real process: nothing lost at 1 kHz on the package's topics, SIGINT/SIGTERM
finalize the bag, SIGKILL leaves it readable up to the last flush, bad arguments fail clearly."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Point32, PointStamped, PolygonStamped, PoseStamped, WrenchStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_process import NodeProcess, TopicProbe, console_script
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64, String

from msg_tools.bag import BagReader
from msg_tools.recorder_counts import TOPIC as COUNTS_TOPIC
from msg_tools.recorder_counts import counts_from_json

pytestmark = pytest.mark.ros

JOINTS = ["ankle_roll", "ankle_pitch", "knee", "hip_pitch", "hip_roll"]
# As the controller publishes: a reliable keep-last writer drops what is not acknowledged when its
# history overflows, so the depth covers a stall of the test process (then a catch-up burst).
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)

# The 1 kHz topics of the package (DESIGN.md) and their types. The tests put them under a prefix
# of their own (given to apc_record as name:type) so that other test runs on the same domain do
# not add to the counts; the contract topics themselves are exercised by the latched ones.
FAST = {
    "clock": Clock,
    "joint_states": JointState,
    "foot/wrench": WrenchStamped,
    "foot/ankle_wrench": WrenchStamped,
    "sim/foot_pose": PoseStamped,
    "sim/applied_wrench": WrenchStamped,
    "joint_commands": JointState,
    "apc/zmp": PointStamped,
    "apc/zmp_model": PointStamped,
    "apc/active": Bool,
    "apc/reference": JointState,
}
PREFIX = f"/rec_test_{os.getpid()}"


def private(topics: dict[str, type]) -> dict[str, type]:
    """Topic -> type under this test run's prefix."""
    return {f"{PREFIX}/{name}": cls for name, cls in topics.items()}


def typed(topics: dict[str, type]) -> list[str]:
    """apc_record's ``name:pkg/msg/Type`` arguments."""
    out = []
    for name, cls in topics.items():
        pkg = cls.__module__.split(".")[0]
        out.append(f"{name}:{pkg}/msg/{cls.__name__}")
    return out


class Publisher:
    """An in-process node on a private context that publishes known sequences at a fixed rate."""

    def __init__(self, probe: TopicProbe, topics: dict[str, type]) -> None:
        self.probe = probe
        self.pubs = {t: probe.node.create_publisher(cls, t, RELIABLE) for t, cls in topics.items()}
        self.msgs = {t: cls() for t, cls in topics.items()}
        for msg in self.msgs.values():
            if isinstance(msg, JointState):
                msg.name = JOINTS
                msg.velocity = [0.0] * 5
                msg.effort = [0.0] * 5
        self.sent = dict.fromkeys(topics, 0)
        self.sent_at: list[float] = []  # monotonic time of each step

    def wait_for_subscriber(self, timeout: float = 15.0) -> bool:
        return self.probe.spin_until(
            lambda: all(p.get_subscription_count() > 0 for p in self.pubs.values()), timeout
        )

    def step(self, k: int) -> None:
        """Publish message k on every topic: stamp k ms, value k."""
        sec, nsec = divmod(k * 1_000_000, 1_000_000_000)
        for topic, msg in self.msgs.items():
            if isinstance(msg, Clock):
                msg.clock.sec, msg.clock.nanosec = sec, nsec
            elif isinstance(msg, Bool):
                msg.data = bool(k % 2)
            elif isinstance(msg, Float64):
                msg.data = float(k)
            else:
                msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
                if isinstance(msg, JointState):
                    msg.position = [float(k)] * 5
                elif isinstance(msg, WrenchStamped):
                    msg.wrench.force.x = float(k)
                elif isinstance(msg, PointStamped):
                    msg.point.x = float(k)
                elif isinstance(msg, PoseStamped):
                    msg.pose.position.x = float(k)
            self.pubs[topic].publish(msg)
            self.sent[topic] += 1
        self.sent_at.append(time.monotonic())

    def run(self, n: int, rate: float = 1000.0, start: int = 0) -> None:
        """n steps at ``rate`` [Hz] on a fixed schedule (after a stall it catches up in a burst)."""
        t0 = time.monotonic()
        for i in range(n):
            target = t0 + i / rate
            while (delay := target - time.monotonic()) > 0:
                time.sleep(delay if delay > 0.0005 else 0)
            self.step(start + i)


def recorder_counts(msg: DiagnosticArray) -> dict[str, int] | None:
    for status in msg.status:
        if status.name == "recorder: bag":
            return {
                kv.key[len("count ") :]: int(kv.value)
                for kv in status.values
                if kv.key.startswith("count ")
            }
    return None


def wait_for_counts(probe: TopicProbe, expected: dict[str, int], timeout: float = 20.0) -> dict:
    """Spin until the recorder's /diagnostics report at least ``expected``; the last report."""
    last: dict[str, int] = {}

    def done() -> bool:
        nonlocal last
        for msg in probe.messages["/diagnostics"]:
            counts = recorder_counts(msg)
            if counts is not None:
                last = counts
        probe.messages["/diagnostics"].clear()
        return all(last.get(t, 0) >= n for t, n in expected.items())

    probe.spin_until(done, timeout)
    return last


def start_recorder(bag: Path, topics: list[str], env: dict, log_dir: Path, *extra: str):
    args = [console_script("apc_record"), "-o", str(bag), "--diagnostics-period", "0.2"]
    args += ["--topics", *topics, *extra]
    return NodeProcess(args, env, log_dir, "recorder")


def warmed_up(probe: TopicProbe, topics: dict[str, type], bag: Path, env: dict,
              log_dir: Path, n: int = 300) -> tuple[Publisher, NodeProcess]:
    """A publisher of ``topics`` and a recorder into ``bag`` that reports holding the first ``n``
    steps of each (the recorder stopped if it does not)."""
    probe.subscribe("/diagnostics", DiagnosticArray, 100)
    pub = Publisher(probe, topics)
    rec = start_recorder(bag, typed(topics), env, log_dir)
    try:
        assert pub.wait_for_subscriber(), rec.output()
        pub.run(n)
        wait_for_counts(probe, dict.fromkeys(topics, n))
    except BaseException:
        rec.stop()
        raise
    return pub, rec


def missing(reader: BagReader, topic: str, n: int) -> list[int]:
    """Steps 0..n-1 whose message on ``topic`` is not in the bag (from the stamps)."""
    seen = set()
    for _, msg in reader.read([topic])[topic]:
        stamp = msg.clock if hasattr(msg, "clock") else msg.header.stamp
        seen.add((stamp.sec * 1_000_000_000 + stamp.nanosec) // 1_000_000)
    return sorted(set(range(n)) - seen)


def test_records_every_message_at_1khz_and_sigint_finalizes(ros_env, domain_id, tmp_path):
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader

    n = 2000  # 2 s at 1 kHz on 12 topics: 24,000 messages
    bag = tmp_path / "bag"
    fast = private(FAST)
    extra = f"{PREFIX}/extra"  # no type given: subscribed once discovery sees the publisher
    latched = f"{PREFIX}/latched"  # likewise, transient local adapted from the publisher's QoS
    with TopicProbe(domain_id, "test_publisher") as probe:
        probe.subscribe("/diagnostics", DiagnosticArray, 100)
        probe.subscribe(COUNTS_TOPIC, String, 100)
        # Latched topics published before the recorder exists must still be recorded; the
        # contract ones are subscribed transient local from the start.
        robot = probe.node.create_publisher(String, "/robot_description", LATCHED)
        robot.publish(String(data=f"<robot name='{PREFIX}'/>"))
        polygon = probe.node.create_publisher(PolygonStamped, "/apc/support_polygon", LATCHED)
        poly = PolygonStamped()
        poly.header.frame_id = PREFIX
        poly.polygon.points = [Point32(x=x, y=y) for x, y in [(-0.05, -0.05), (0.1, -0.05)]]
        polygon.publish(poly)
        probe.node.create_publisher(String, latched, LATCHED).publish(String(data="once"))
        pub = Publisher(probe, {**fast, extra: Float64})
        topics = [*typed(fast), extra, latched, "/robot_description", "/apc/support_polygon"]
        rec = start_recorder(bag, topics, ros_env, tmp_path)
        try:
            assert pub.wait_for_subscriber(), rec.output()
            pub.run(n)
            expected = dict(pub.sent)
            counts = wait_for_counts(probe, {**expected, latched: 1, "/robot_description": 1})
            # The same numbers on the topic meant for programs (what apc_bringup reads).
            probe.messages[COUNTS_TOPIC].clear()
            probe.spin_until(lambda: bool(probe.messages[COUNTS_TOPIC]), 5.0)
            topic_counts = counts_from_json(probe.messages[COUNTS_TOPIC][-1].data)
        finally:
            code = rec.stop(signal.SIGINT)
    out = rec.log_path.read_text()
    assert code == 0, out
    assert {t: counts.get(t) for t in expected} == expected, out
    assert {t: topic_counts.get(t) for t in expected} == expected, topic_counts
    assert counts.get(latched) == 1, counts
    assert counts.get("/robot_description", 0) >= 1 and counts.get("/apc/support_polygon", 0) >= 1
    assert f"{PREFIX}/joint_states" in out and " 2000 " in out, out
    assert "missing upstream" not in out, out  # no gap in the publishers' sequence numbers

    # the bag: metadata.yaml counts == published, readable by rosbags and mcap-ros2-support
    assert (bag / "metadata.yaml").is_file()
    with AnyReader([bag]) as reader:
        by_topic = {c.topic: c for c in reader.connections}
        assert {t: by_topic[t].msgcount for t in expected} == expected
        for topic in (latched, "/robot_description"):
            qos = by_topic[topic].ext.offered_qos_profiles
            assert qos and qos[0].durability.name == "TRANSIENT_LOCAL", topic
        robots = [
            reader.deserialize(raw, c.msgtype).data
            for c, _, raw in reader.messages(connections=[by_topic["/robot_description"]])
        ]
        assert f"<robot name='{PREFIX}'/>" in robots
    mcap_file = next(bag.glob("*.mcap"))
    wrenches = list(read_ros2_messages(str(mcap_file), topics=[f"{PREFIX}/sim/applied_wrench"]))
    assert [m.ros_msg.wrench.force.x for m in wrenches] == [float(k) for k in range(n)]
    assert "MSG: geometry_msgs/Vector3" in wrenches[0].schema.data.decode()  # schema embedded
    # log time = receive time (system clock), increasing within a topic
    logs = [m.log_time_ns for m in wrenches]
    assert logs == sorted(logs) and abs(logs[0] / 1e9 - time.time()) < 600
    with BagReader(bag) as reader:
        assert reader.complete
        for topic, cls in fast.items():
            if cls is not Bool:  # no stamp to tell the steps apart
                assert missing(reader, topic, n) == [], topic
        values = [m.data for _, m in reader.read([extra])[extra]]
        assert values == [float(k) for k in range(n)]


def test_a_stop_while_publishers_run_ends_every_topic_at_the_same_step(
        ros_env, domain_id, tmp_path):
    """SIGINT while a sim-like publisher goes on (a recording stopped by hand in the middle of a
    run): the bag ends at the stop on every topic, at most inside the last step (its topics go
    out one after the other), with no hole before; read back with rosbags."""
    import threading

    from rosbags.highlevel import AnyReader

    bag = tmp_path / "bag"
    # In the sim's order within a step: the wrench, the pose, then the state.
    topics = private({"foot/wrench": WrenchStamped, "sim/foot_pose": PoseStamped,
                      "joint_states": JointState})  # fmt: skip
    with TopicProbe(domain_id, "test_publisher") as probe:
        pub, rec = warmed_up(probe, topics, bag, ros_env, tmp_path)
        publishing = threading.Thread(target=pub.run, args=(4000, 1000.0, 300))
        publishing.start()
        try:
            time.sleep(0.5)
            code = rec.stop(signal.SIGINT)  # the publisher goes on through the drain
            alive_after = publishing.is_alive()
        finally:
            rec.stop()
            publishing.join()
    out = rec.log_path.read_text()
    assert code == 0, out
    assert alive_after, "the publisher stopped before the recorder: nothing was cut"
    assert "published after the stop left out" in out, out
    steps: dict[str, list[int]] = {}
    with AnyReader([bag]) as reader:
        for c, _, raw in reader.messages():
            stamp = reader.deserialize(raw, c.msgtype).header.stamp
            steps.setdefault(c.topic, []).append(stamp.sec * 1000 + stamp.nanosec // 1_000_000)
    last = {t: max(v) for t, v in steps.items()}
    for topic, held in steps.items():
        assert sorted(held) == list(range(last[topic] + 1)), topic  # no hole, no repeat
    order = list(topics)
    assert last[order[0]] >= last[order[1]] >= last[order[2]] >= last[order[0]] - 1, last
    assert 300 < last[order[2]] < 4300 - 1, last  # cut in the middle of the run


def test_sigterm_finalizes_the_bag(ros_env, domain_id, tmp_path):
    bag = tmp_path / "bag"
    topics = private({"joint_states": JointState, "foot/wrench": WrenchStamped})
    with TopicProbe(domain_id, "test_publisher") as probe:
        _, rec = warmed_up(probe, topics, bag, ros_env, tmp_path)
        code = rec.stop(signal.SIGTERM)
    assert code == 0, rec.log_path.read_text()
    with BagReader(bag) as reader:
        assert reader.complete
        counts = {t: i.message_count for t, i in reader.topics.items()}
        assert counts == dict.fromkeys(topics, 300), [missing(reader, t, 300) for t in topics]


def test_sigkill_leaves_the_bag_readable_up_to_the_last_flush(ros_env, domain_id, tmp_path):
    bag = tmp_path / "bag"
    topics = private({"joint_states": JointState, "foot/wrench": WrenchStamped, "apc/active": Bool})
    with TopicProbe(domain_id, "test_publisher") as probe:
        pub = Publisher(probe, topics)
        rec = start_recorder(bag, typed(topics), ros_env, tmp_path)
        try:
            assert pub.wait_for_subscriber(), rec.output()
            pub.run(2500)  # still publishing when killed
            killed_at = time.monotonic()
            code = rec.stop(signal.SIGKILL)
            pub.run(10, start=2500)
        finally:
            rec.stop()
    assert code == -signal.SIGKILL
    assert not (bag / "metadata.yaml").exists()
    old = sum(1 for t in pub.sent_at if t < killed_at - 1.5)  # published > 1.5 s before the kill
    js = f"{PREFIX}/joint_states"
    with BagReader(bag) as reader:
        assert not reader.complete and reader.notes
        for topic in topics:
            assert reader.topics[topic].message_count >= old, (topic, old)
        ks = [m.position[0] for _, m in reader.read([js])[js]]
        assert ks == [float(k) for k in range(len(ks))]  # in order, no hole

    fixed = subprocess.run(
        [console_script("apc_record"), "--reindex", str(bag)],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert fixed.returncode == 0, fixed.stderr
    assert "rewritten" in fixed.stdout
    with BagReader(bag) as reader:
        assert reader.complete and (bag / "metadata.yaml").is_file()
        assert reader.topics[js].message_count == len(ks)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["-o", "{existing}"], "exists already"),
        (["--topics", "/x:not_a_type"], "must be pkg/msg/Type"),
        (["--reindex", "{existing}"], "holds no .mcap file"),
        (["--reindex", "{missing}"], "is not a bag directory"),
        (["--take-period", "0.5"], "--take-period=0.5 must be in (0, 0.1] s"),
        (["--take-period", "0"], "--take-period=0.0 must be in (0, 0.1] s"),
    ],
)
def test_bad_arguments_fail_with_a_clear_message(ros_env, tmp_path, args, message):
    args = [a.format(existing=tmp_path, missing=tmp_path / "nope") for a in args]
    if "-o" not in args and "--reindex" not in args:
        args = ["-o", str(tmp_path / "bag"), *args]
    result = subprocess.run(
        [console_script("apc_record"), *args],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert message in result.stderr
    assert "Traceback" not in result.stderr
