"""The pre-serialized encoders (``*_cdr``) against rclpy: what they send deserializes to the
message the object path would have sent, for the frames, sizes and values the loop uses."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped, PoseStamped, WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from msg_tools import conversions as c

JOINTS = ("ankle_roll", "ankle_pitch", "knee", "hip_pitch", "hip_roll")
FRAMES = ("", "a", "sole", "world", "ankle_link", "trunk,waist", "ünï")
STAMPS = (0, 1, 999_999_999, 1_000_000_000, 12_345_678_901, 2**31 * 1_000_000_000 - 1)


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("stamp", STAMPS)
def test_wrench_point_pose_round_trip(frame: str, stamp: int) -> None:
    w = np.array([1.5, -2.0, 29.4, 0.125, -1e-9, math.nan])
    got = deserialize_message(c.wrench_stamped_cdr(stamp, frame, w), WrenchStamped)
    assert repr(got) == repr(c.array_to_wrench(stamp, frame, w))
    for xyz in (np.array([0.01, -0.02]), np.array([1.0, 2.0, 3.0])):
        got = deserialize_message(c.point_stamped_cdr(stamp, frame, xyz), PointStamped)
        assert repr(got) == repr(c.array_to_point(stamp, frame, xyz))
    pos, quat = np.array([0.1, 0.2, 0.0]), np.array([0.0, 0.0, 0.38268343, 0.92387953])
    got = deserialize_message(c.pose_stamped_cdr(stamp, frame, pos, quat), PoseStamped)
    assert repr(got) == repr(c.arrays_to_pose(stamp, frame, pos, quat))


@pytest.mark.parametrize("stamp", STAMPS)
def test_clock_and_bool(stamp: int) -> None:
    got = deserialize_message(c.clock_cdr(stamp), Clock)
    assert (got.clock.sec, got.clock.nanosec) == divmod(stamp, 1_000_000_000)
    for value in (True, False):
        assert deserialize_message(c.bool_cdr(value), Bool).data is value


@pytest.mark.parametrize("frame", ("", "x", "base"))
@pytest.mark.parametrize("names", (JOINTS, ("a",), ("a", "bb", "ccc"), ("abc", "d", "efgh")))
def test_joint_state_round_trip(frame: str, names: tuple[str, ...]) -> None:
    n = len(names)
    rng = np.random.default_rng(n)
    q, v, e = (rng.normal(size=n) for _ in range(3))
    for fields in ((q, v, e), (None, None, e), (q, v, None), (q, None, None), (None, None, None)):
        data = c.joint_state_cdr(7_000_000, names, *fields, frame_id=frame)
        got = deserialize_message(data, JointState)
        assert list(got.name) == list(names) and got.header.frame_id == frame
        assert (got.header.stamp.sec, got.header.stamp.nanosec) == (0, 7_000_000)
        for field, values in zip(("position", "velocity", "effort"), fields, strict=True):
            expect = [] if values is None else values.tolist()
            assert list(getattr(got, field)) == expect
    # The command pair: what the controller sends is what the simulator reads.
    got = deserialize_message(c.joint_state_cdr(5, names, None, None, e), JointState)
    stamp, effort = c.joint_command_to_efforts(got, names)
    assert stamp == 5 and effort.tolist() == e.tolist()
    got = deserialize_message(c.joint_state_cdr(5, names, q, v, e), JointState)
    stamp, q2, v2, e2 = c.joint_state_to_arrays(got, names)
    assert (q2.tolist(), v2.tolist(), e2.tolist()) == (q.tolist(), v.tolist(), e.tolist())


def test_same_bytes_as_rclpy_apart_from_padding() -> None:
    """Lengths agree with rclpy's serializer (its padding bytes are not zeroed, ours are)."""
    w = np.arange(6.0)
    assert len(c.wrench_stamped_cdr(1, "sole", w)) == len(
        serialize_message(c.array_to_wrench(1, "sole", w)))
    assert len(c.bool_cdr(True)) == len(serialize_message(Bool(data=True)))
    assert c.clock_cdr(3) == serialize_message(Clock(clock=c.ns_to_stamp(3)))
