"""apc_report reads bags it did not record: a real run's topics re-written with rosbags'
rosbag2 writer (the layout of ``ros2 bag record -s mcap``) give the same metrics as the
package's own bag; the coverage it reports agrees with an independent reader (rosbags)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from ros_process import console_script
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from scenario_files import short_scenario

from apc_controller import report
from apc_controller.report.coverage import STEP_TOPICS, run_topics

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]


def rewrite_with_rosbags(src: Path, dst: Path) -> None:
    """Every message of ``src`` into a new rosbag2 bag written by rosbags (MCAP, version 9),
    with its log time, type and QoS, as ``ros2 bag record -s mcap`` would have stored it."""
    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([src]) as reader:
        writer = Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        try:
            out = {
                c.id: writer.add_connection(
                    c.topic, c.msgtype, typestore=store,
                    offered_qos_profiles=getattr(c.ext, "offered_qos_profiles", ()))
                for c in reader.connections
            }  # fmt: skip
            for conn, log_time, data in reader.messages():
                writer.write(out[conn.id], log_time, data)
        finally:
            writer.close()


def distinct_stamps(bag: Path) -> dict[str, tuple[int, int, int]]:
    """Per stamped per-step topic: (distinct stamps, first, last) [ns], read by rosbags."""
    seen: dict[str, set[int]] = {}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in STEP_TOPICS
                 and c.topic != "/apc/active"]  # fmt: skip
        for conn, _, data in reader.messages(connections=conns):
            msg = reader.deserialize(data, conn.msgtype)
            stamp = msg.clock if conn.topic == "/clock" else msg.header.stamp
            seen.setdefault(conn.topic, set()).add(stamp.sec * 10**9 + stamp.nanosec)
    return {t: (len(s), min(s), max(s)) for t, s in seen.items()}


def test_a_bag_written_by_rosbags_gives_the_same_metrics(tmp_path, ros_env):
    run = tmp_path / "run"
    result = subprocess.run(
        [console_script("apc_bringup"), str(short_scenario(tmp_path)), "--output", str(run)],
        env=ros_env, capture_output=True, text=True, timeout=240)  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    ours = report.write_report(run / "bag", tmp_path / "ours", figures=False, echo=False)

    rewrite_with_rosbags(run / "bag", tmp_path / "rosbags_bag")
    assert (tmp_path / "rosbags_bag" / "metadata.yaml").is_file()
    assert list((tmp_path / "rosbags_bag").glob("*.mcap"))
    theirs = report.write_report(tmp_path / "rosbags_bag", tmp_path / "theirs", figures=False,
                                 echo=False)  # fmt: skip
    assert theirs["steps"] > 900 and theirs["pushes"]  # a real run, not an empty one
    differing = [k for k in ours if k != "source" and ours[k] != theirs.get(k)]
    assert differing == [], {k: (ours[k], theirs.get(k)) for k in differing}

    # the coverage agrees with what rosbags reads from the bag
    dt = ours["coverage"]["step_s"]
    for topic, (count, first, last) in distinct_stamps(run / "bag").items():
        got = ours["coverage"]["topics"][topic]
        assert got["steps"] == count, topic
        assert (got["first"], got["last"]) == (round(first / 1e9 / dt), round(last / 1e9 / dt))
    with AnyReader([run / "bag"]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    for topic, got in ours["coverage"]["topics"].items():
        assert got["messages"] == counts[topic], topic
    if ours["complete"]:
        first, last = ours["coverage"]["span_steps"]
        assert ours["steps"] == last - first + 1
        # every per-step topic of the run (no ankle sensor: the controller reads /foot/wrench)
        np.testing.assert_equal(sorted(ours["coverage"]["topics"]), sorted(run_topics(False)))
