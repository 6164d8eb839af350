"""BagWriter / BagReader / reindex: the bag is what rosbag2 writes, reads back with rosbags and
mcap-ros2-support, and survives a SIGKILL up to its last flush."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.typesys import Stores, get_typestore

from msg_tools.bag import (
    SEPARATOR,
    BagError,
    BagReader,
    BagWriter,
    message_definition,
    qos_profile_dict,
    reindex,
    type_hash,
)

STORE = get_typestore(Stores.ROS2_JAZZY)
JOINTS = ["ankle_roll", "ankle_pitch", "knee", "hip_pitch", "hip_roll"]


def joint_state(k: int) -> bytes:
    """A JointState at t = k ms whose positions encode k."""
    T = STORE.types
    sec, nsec = divmod(k * 1_000_000, 1_000_000_000)
    msg = T["sensor_msgs/msg/JointState"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=""
        ),
        name=JOINTS,
        position=np.full(5, float(k)),
        velocity=np.zeros(5),
        effort=np.ones(5),
    )
    return bytes(STORE.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


def wrench(k: int) -> bytes:
    T = STORE.types
    msg = T["geometry_msgs/msg/WrenchStamped"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=k), frame_id="trunk"
        ),
        wrench=T["geometry_msgs/msg/Wrench"](
            force=T["geometry_msgs/msg/Vector3"](x=float(k), y=0.0, z=0.0),
            torque=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
        ),
    )
    return bytes(STORE.serialize_cdr(msg, "geometry_msgs/msg/WrenchStamped"))


def latched_string(text: str) -> bytes:
    msg = STORE.types["std_msgs/msg/String"](data=text)
    return bytes(STORE.serialize_cdr(msg, "std_msgs/msg/String"))


def write_small_bag(path: Path, n: int = 300) -> None:
    with BagWriter(path) as w:
        js = w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        wr = w.add_topic("/sim/applied_wrench", "geometry_msgs/msg/WrenchStamped")
        rd = w.add_topic(
            "/robot_description",
            "std_msgs/msg/String",
            offered_qos_profiles=[qos_profile_dict(durability="transient_local", depth=1)],
        )
        w.add_topic("/apc/active", "std_msgs/msg/Bool")  # declared, never written
        t0 = 1_700_000_000_000_000_000
        w.write(rd, t0, latched_string("<robot/>"))
        for k in range(n):
            w.write(js, t0 + k * 1_000_000, joint_state(k))
            w.write(wr, t0 + k * 1_000_000 + 10, wrench(k))


def test_message_definition_is_the_ros2msg_layout():
    text = message_definition("sensor_msgs/msg/JointState")
    assert text.startswith("# This is a message that holds data")
    assert "std_msgs/Header header" in text
    blocks = text.split(SEPARATOR + "\n")
    assert [b.splitlines()[0] for b in blocks[1:]] == [
        "MSG: std_msgs/Header",
        "MSG: builtin_interfaces/Time",
    ]
    nested = message_definition("diagnostic_msgs/msg/DiagnosticArray")
    assert nested.count("MSG: diagnostic_msgs/KeyValue") == 1
    assert nested.count("MSG: std_msgs/Header") == 1


def test_type_hash_agrees_with_rosbags():
    for t in ("sensor_msgs/msg/JointState", "geometry_msgs/msg/WrenchStamped", "std_msgs/msg/Bool"):
        assert type_hash(t) == STORE.hash_rihs01(t)


def test_unknown_type_is_a_clear_error(tmp_path):
    with pytest.raises(BagError, match="no message definition"):
        message_definition("nope_msgs/msg/Nothing")
    with pytest.raises(BagError, match="not a message type"):
        message_definition("JointState")


def test_bag_reads_back_with_rosbags_mcap_and_our_reader(tmp_path):
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "bag"
    write_small_bag(bag)
    assert sorted(p.name for p in bag.iterdir()) == ["bag_0.mcap", "metadata.yaml"]

    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["message_count"] == 601
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert topics["/joint_states"]["message_count"] == 300
    assert topics["/apc/active"]["message_count"] == 0
    assert (
        topics["/robot_description"]["topic_metadata"]["offered_qos_profiles"][0]["durability"]
        == "transient_local"
    )
    assert topics["/joint_states"]["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
    assert meta["duration"]["nanoseconds"] == 299 * 1_000_000 + 10

    with AnyReader([bag]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert conns["/joint_states"].msgcount == 300
        assert conns["/robot_description"].ext.offered_qos_profiles[0].durability.name == (
            "TRANSIENT_LOCAL"
        )
        positions = [
            reader.deserialize(raw, c.msgtype).position[0]
            for c, _, raw in reader.messages(connections=[conns["/joint_states"]])
        ]
        assert positions == [float(k) for k in range(300)]

    # mcap-ros2-support decodes with the embedded schemas only (no ROS installation needed)
    msgs = list(read_ros2_messages(str(bag / "bag_0.mcap"), topics=["/sim/applied_wrench"]))
    assert len(msgs) == 300
    assert msgs[7].ros_msg.wrench.force.x == 7.0
    assert msgs[7].ros_msg.header.frame_id == "trunk"
    assert msgs[0].schema.encoding == "ros2msg"

    with BagReader(bag) as reader:
        assert reader.complete and reader.notes == []
        assert reader.topics["/joint_states"].message_count == 300
        assert reader.topics["/apc/active"].message_count == 0
        data = reader.read(["/joint_states", "/robot_description", "/not/there"])
        assert set(data) == {"/joint_states", "/robot_description"}
        assert data["/robot_description"][0][1].data == "<robot/>"
        assert [m.position[0] for _, m in data["/joint_states"]] == [float(k) for k in range(300)]


def test_writer_refuses_an_existing_directory_and_bad_options(tmp_path):
    with pytest.raises(BagError, match="exists already"):
        BagWriter(tmp_path)
    with pytest.raises(BagError, match="compression"):
        BagWriter(tmp_path / "x", compression="bz2")
    with pytest.raises(BagError, match="flush_interval_s"):
        BagWriter(tmp_path / "y", flush_interval_s=0)


def test_flush_interval_bounds_what_is_in_memory(tmp_path):
    w = BagWriter(tmp_path / "bag", flush_interval_s=0.05, compression="none")
    ch = w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    size0 = w.file_path.stat().st_size
    w.write(ch, 1, joint_state(1))
    time.sleep(0.06)
    assert w.maybe_flush()
    assert w.file_path.stat().st_size > size0 + len(joint_state(1))
    assert not w.maybe_flush()  # just flushed
    w.close()


def test_reader_errors_are_clear(tmp_path):
    with pytest.raises(BagError, match="does not exist"):
        BagReader(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="no metadata.yaml and no .mcap"):
        BagReader(tmp_path / "empty")
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    with pytest.raises(BagError, match="not a bag"):
        BagReader(text)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "metadata.yaml").write_text("just: text\n")
    with pytest.raises(BagError, match="not a rosbag2 metadata file"):
        BagReader(bad)


def test_truncated_file_keeps_every_complete_chunk(tmp_path):
    bag = tmp_path / "bag"
    w = BagWriter(bag, flush_interval_s=1000)
    ch = w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    for k in range(100):
        w.write(ch, k, joint_state(k))
    w.flush()
    good = w.file_path.stat().st_size
    for k in range(100, 200):
        w.write(ch, k, joint_state(k))
    w.flush()
    w.close()
    # Cut into the second chunk and drop metadata.yaml: what a crash mid-write leaves.
    full = w.file_path.read_bytes()
    (bag / "metadata.yaml").unlink()
    w.file_path.write_bytes(full[: good + 40])  # inside the second chunk record
    with BagReader(bag) as reader:
        assert not reader.complete
        assert any("cut off" in n for n in reader.notes), reader.notes
        assert reader.topics["/joint_states"].message_count == 100
        ks = [m.position[0] for _, m in reader.read(["/joint_states"])["/joint_states"]]
        assert ks == [float(k) for k in range(100)]


KILLED_WRITER = textwrap.dedent(
    """
    import sys, time
    from msg_tools.bag import BagWriter
    sys.path.insert(0, {test_dir!r})
    from test_bag import joint_state
    w = BagWriter({bag!r}, flush_interval_s=0.1)
    ch = w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    k = 0
    flushes = w.flushes
    while True:
        w.write(ch, time.time_ns(), joint_state(k))
        k += 1
        w.maybe_flush()
        if w.flushes != flushes:
            flushes = w.flushes
            print("flushed", k, flush=True)
        time.sleep(0.0005)
    """
)


def test_sigkilled_writer_leaves_a_bag_readable_up_to_its_last_flush(tmp_path):
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "bag"
    script = KILLED_WRITER.format(test_dir=str(Path(__file__).parent), bag=str(bag))
    proc = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env=os.environ.copy()
    )
    flushed = 0
    try:
        while flushed < 500:
            line = proc.stdout.readline()
            assert line, "writer died"
            flushed = int(line.split()[1])
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
        proc.stdout.close()
    assert not (bag / "metadata.yaml").exists()
    with BagReader(bag) as reader:
        assert not reader.complete
        n = reader.topics["/joint_states"].message_count
        assert n >= flushed
        ks = [m.position[0] for _, m in reader.read(["/joint_states"])["/joint_states"]]
        assert ks == [float(k) for k in range(n)]

    result = reindex(bag)
    assert result.rewritten and result.counts == {"/joint_states": n}
    assert (bag / "metadata.yaml").is_file()
    assert sorted(p.name for p in bag.iterdir()) == ["bag_0.mcap", "metadata.yaml"]
    with AnyReader([bag]) as reader:
        assert reader.connections[0].msgcount == n
    assert sum(1 for _ in read_ros2_messages(str(bag / "bag_0.mcap"))) == n
    assert not reindex(bag).rewritten  # complete now: left alone


def test_core_does_not_import_rclpy():
    code = "import sys, msg_tools.bag; assert 'rclpy' not in sys.modules, 'rclpy imported'"
    subprocess.run([sys.executable, "-c", code], check=True, env=os.environ.copy())


@pytest.mark.parametrize("storage", ["MCAP", "SQLITE3"])
def test_reader_opens_bags_of_another_writer(tmp_path, storage):
    """rosbags' writer lays bags out as Jazzy's rosbag2 does (MCAP and sqlite3 storage)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    bag = tmp_path / "other"
    with Writer(bag, version=9, storage_plugin=getattr(StoragePlugin, storage)) as writer:
        conn = writer.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=STORE)
        for k in range(50):
            writer.write(conn, 1_000 + k, joint_state(k))
    with BagReader(bag) as reader:
        assert reader.complete
        assert reader.topics["/joint_states"].message_count == 50
        ks = [m.position[0] for _, m in reader.read(["/joint_states"])["/joint_states"]]
        assert ks == [float(k) for k in range(50)]
