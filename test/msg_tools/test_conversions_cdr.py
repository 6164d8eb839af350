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

from msg_tools import cdr
from msg_tools import conversions as c

JOINTS = ("ankle_roll", "ankle_pitch", "knee", "hip_pitch", "hip_roll")
FRAMES = ("", "a", "sole", "world", "ankle_link", "trunk,waist", "ünï")
STAMPS = (0, 1, 999_999_999, 1_000_000_000, 12_345_678_901, 2**31 * 1_000_000_000 - 1)


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("stamp", STAMPS)
def test_wrench_point_pose_round_trip(frame: str, stamp: int) -> None:
    w = np.array([1.5, -2.0, 29.4, 0.125, -1e-9, math.nan])
    got = deserialize_message(cdr.wrench_stamped_cdr(stamp, frame, w), WrenchStamped)
    assert repr(got) == repr(c.array_to_wrench(stamp, frame, w))
    for xyz in (np.array([0.01, -0.02]), np.array([1.0, 2.0, 3.0])):
        got = deserialize_message(cdr.point_stamped_cdr(stamp, frame, xyz), PointStamped)
        assert repr(got) == repr(c.array_to_point(stamp, frame, xyz))
    pos, quat = np.array([0.1, 0.2, 0.0]), np.array([0.0, 0.0, 0.38268343, 0.92387953])
    got = deserialize_message(cdr.pose_stamped_cdr(stamp, frame, pos, quat), PoseStamped)
    assert repr(got) == repr(c.arrays_to_pose(stamp, frame, pos, quat))


@pytest.mark.parametrize("stamp", STAMPS)
def test_clock_and_bool(stamp: int) -> None:
    got = deserialize_message(cdr.clock_cdr(stamp), Clock)
    assert (got.clock.sec, got.clock.nanosec) == divmod(stamp, 1_000_000_000)
    assert cdr.clock_from_cdr(cdr.clock_cdr(stamp)) == stamp
    assert cdr.clock_from_cdr(serialize_message(Clock(clock=c.ns_to_stamp(stamp)))) == stamp
    for bad in (b"", b"\x01\x00\x00\x00" + bytes(8), cdr.clock_cdr(stamp)[:-1]):
        with pytest.raises(c.ConversionError):
            cdr.clock_from_cdr(bad)
    for value in (True, False):
        assert deserialize_message(cdr.bool_cdr(value), Bool).data is value


@pytest.mark.parametrize("frame", ("", "x", "base"))
@pytest.mark.parametrize("names", (JOINTS, ("a",), ("a", "bb", "ccc"), ("abc", "d", "efgh")))
def test_joint_state_round_trip(frame: str, names: tuple[str, ...]) -> None:
    n = len(names)
    rng = np.random.default_rng(n)
    q, v, e = (rng.normal(size=n) for _ in range(3))
    for fields in ((q, v, e), (None, None, e), (q, v, None), (q, None, None), (None, None, None)):
        data = cdr.joint_state_cdr(7_000_000, names, *fields, frame_id=frame)
        got = deserialize_message(data, JointState)
        assert list(got.name) == list(names) and got.header.frame_id == frame
        assert (got.header.stamp.sec, got.header.stamp.nanosec) == (0, 7_000_000)
        for field, values in zip(("position", "velocity", "effort"), fields, strict=True):
            expect = [] if values is None else values.tolist()
            assert list(getattr(got, field)) == expect
    # The command pair: what the controller sends is what the simulator reads.
    got = deserialize_message(cdr.joint_state_cdr(5, names, None, None, e), JointState)
    stamp, effort = c.joint_command_to_efforts(got, names)
    assert stamp == 5 and effort.tolist() == e.tolist()
    got = deserialize_message(cdr.joint_state_cdr(5, names, q, v, e), JointState)
    stamp, q2, v2, e2 = c.joint_state_to_arrays(got, names)
    assert (q2.tolist(), v2.tolist(), e2.tolist()) == (q.tolist(), v.tolist(), e.tolist())


def test_same_bytes_as_rclpy_apart_from_padding() -> None:
    """Lengths agree with rclpy's serializer (its padding bytes are not zeroed, ours are)."""
    w = np.arange(6.0)
    assert len(cdr.wrench_stamped_cdr(1, "sole", w)) == len(
        serialize_message(c.array_to_wrench(1, "sole", w)))
    assert len(cdr.bool_cdr(True)) == len(serialize_message(Bool(data=True)))
    assert cdr.clock_cdr(3) == serialize_message(Clock(clock=c.ns_to_stamp(3)))


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("stamp", STAMPS)
def test_raw_decoders_read_what_rclpy_and_the_encoders_write(frame: str, stamp: int) -> None:
    w = np.array([1.5, -2.0, 29.4, 0.125, -1e-9, math.inf])
    for data in (cdr.wrench_stamped_cdr(stamp, frame, w),
                 serialize_message(c.array_to_wrench(stamp, frame, w))):
        got_stamp, got_frame, got = cdr.wrench_stamped_from_cdr(bytes(data))
        assert (got_stamp, got_frame, got.tolist()) == (stamp, frame, w.tolist())
    pos, quat = np.array([0.1, 0.2, -0.3]), np.array([0.0, 0.1, 0.2, 0.97])
    for data in (cdr.pose_stamped_cdr(stamp, frame, pos, quat),
                 serialize_message(c.arrays_to_pose(stamp, frame, pos, quat))):
        got_stamp, got_frame, p, q = cdr.pose_stamped_from_cdr(bytes(data))
        assert (got_stamp, got_frame, p.tolist(), q.tolist()) == (stamp, frame, pos.tolist(),
                                                                   quat.tolist())


@pytest.mark.parametrize("data", [b"", b"\x00\x01\x00\x00", b"\x01\x00\x00\x00" + bytes(60),
                                  b"\x00\x01\x00\x00" + bytes(8) + b"\xff\xff\x00\x00",
                                  cdr.wrench_stamped_cdr(1, "sole", np.zeros(6))[:-1]])
def test_raw_decoders_refuse_what_is_not_a_message(data: bytes) -> None:
    with pytest.raises(c.ConversionError):
        cdr.wrench_stamped_from_cdr(data)
    with pytest.raises(c.ConversionError):
        cdr.pose_stamped_from_cdr(data[:40])


@pytest.mark.parametrize("names", (JOINTS, ("a",), ("a", "bb", "ccc"), tuple(reversed(JOINTS))))
def test_raw_joint_state_matches_the_message_path(names: tuple[str, ...]) -> None:
    n = len(names)
    q, v, e = (np.linspace(-1.0, 1.0, n) * k for k in (1.0, 2.0, 3.0))
    want = list(JOINTS) if set(names) == set(JOINTS) else list(names)
    for fields in ((q, v, e), (q, v, None)):
        for data in (cdr.joint_state_cdr(9_000_000, names, *fields),
                     serialize_message(c.arrays_to_joint_state(9_000_000, names, *fields))):
            data = bytes(data)
            stamp, got_names, *_ = cdr.joint_state_from_cdr(data)
            assert (stamp, got_names) == (9_000_000, names)
            got = cdr.raw_joint_state_to_arrays(data, want)
            expect = c.joint_state_to_arrays(deserialize_message(data, JointState), want)
            assert got[0] == expect[0]
            for a, b in zip(got[1:], expect[1:], strict=True):
                assert a.tolist() == b.tolist()
    data = cdr.joint_state_cdr(4, names, None, None, e)
    assert cdr.raw_joint_command_to_efforts(data, want)[1].tolist() == c.joint_command_to_efforts(
        deserialize_message(data, JointState), want)[1].tolist()


def test_raw_joint_state_refuses_what_the_message_path_refuses() -> None:
    q = np.zeros(5)
    bad = {
        "missing": cdr.joint_state_cdr(1, JOINTS[:4], q[:4], q[:4]),
        "unknown": cdr.joint_state_cdr(1, (*JOINTS[:4], "elbow"), q, q),
        "duplicate": cdr.joint_state_cdr(1, (*JOINTS[:4], "knee"), q, q),
        "nan": cdr.joint_state_cdr(1, JOINTS, np.array([0, 0, math.nan, 0, 0.0]), q),
        "lengths": cdr.joint_state_cdr(1, JOINTS, q[:3], q),
        "truncated": cdr.joint_state_cdr(1, JOINTS, q, q)[:-3],
        "empty": b"",
    }
    short_effort = cdr.joint_state_cdr(1, JOINTS, None, None, q[:3])
    for why, data in bad.items():
        with pytest.raises(c.ConversionError):
            cdr.raw_joint_state_to_arrays(data, JOINTS)
        with pytest.raises(c.ConversionError):
            cdr.raw_joint_command_to_efforts(data if why != "lengths" else short_effort, JOINTS)
    with pytest.raises(c.ConversionError, match="no effort"):
        cdr.raw_joint_command_to_efforts(cdr.joint_state_cdr(1, JOINTS, q, q), JOINTS)


def test_stamp_from_cdr_reads_any_stamped_message() -> None:
    assert cdr.stamp_from_cdr(cdr.joint_state_cdr(12_000_000, JOINTS, None, None, np.zeros(5))) == (
        12_000_000)
    assert cdr.stamp_from_cdr(bytes(serialize_message(c.array_to_point(7, "sole", [0, 0])))) == 7
    with pytest.raises(c.ConversionError):
        cdr.stamp_from_cdr(b"\x00\x01\x00\x00")


@pytest.mark.parametrize("stamp", STAMPS)
def test_point_clock_bool_decoders_read_what_rclpy_and_the_encoders_write(stamp: int) -> None:
    xyz = np.array([0.125, -0.25, 3.0])
    for frame in FRAMES:
        for data in (cdr.point_stamped_cdr(stamp, frame, xyz),
                     serialize_message(c.array_to_point(stamp, frame, xyz))):
            got_stamp, got_frame, got = cdr.point_stamped_from_cdr(bytes(data))
            assert (got_stamp, got_frame, got.tolist()) == (stamp, frame, xyz.tolist())
    for data in (cdr.clock_cdr(stamp), serialize_message(Clock(clock=c.ns_to_stamp(stamp)))):
        assert cdr.clock_from_cdr(bytes(data)) == stamp
    for value in (True, False):
        for data in (cdr.bool_cdr(value), serialize_message(Bool(data=value))):
            assert cdr.bool_from_cdr(bytes(data)) is value
    for bad in (b"", b"\x01\x00\x00\x00" + bytes(12), b"\x00\x01\x00\x00"):
        with pytest.raises(c.ConversionError):
            cdr.clock_from_cdr(bad)
        with pytest.raises(c.ConversionError):
            cdr.bool_from_cdr(bad)
        with pytest.raises(c.ConversionError):
            cdr.point_stamped_from_cdr(bad)
