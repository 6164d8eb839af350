"""Round trips of every conversion pair, reordering by name, and the rejections."""

import math

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from msg_tools.conversions import (
    ConversionError,
    array_to_point,
    array_to_wrench,
    arrays_to_joint_state,
    arrays_to_pose,
    efforts_to_float64_array,
    efforts_to_joint_command,
    float64_array_to_efforts,
    joint_command_to_efforts,
    joint_state_to_arrays,
    ns_to_stamp,
    point_to_array,
    polygon_to_vertices,
    pose_to_arrays,
    seconds_to_ns,
    stamp_to_ns,
    vertices_to_polygon,
    wrench_to_array,
)

JOINTS = ("ankle_roll", "ankle_pitch", "knee", "hip_pitch", "hip_roll")


def test_stamp_round_trip_is_exact_for_millisecond_steps():
    for k in (0, 1, 999, 1000, 2500, 10_000, 123_456_789):
        ns = seconds_to_ns(k * 0.001)
        assert ns == k * 1_000_000
        assert stamp_to_ns(ns_to_stamp(ns)) == ns


def test_joint_state_round_trip_and_reuse():
    q, v, e = np.arange(5.0), -np.arange(5.0), np.full(5, 0.5)
    msg = arrays_to_joint_state(2_500_000_000, JOINTS, q, v, e)
    stamp, q2, v2, e2 = joint_state_to_arrays(msg, JOINTS)
    assert stamp == 2_500_000_000
    np.testing.assert_array_equal(q2, q)
    np.testing.assert_array_equal(v2, v)
    np.testing.assert_array_equal(e2, e)
    same = arrays_to_joint_state(1, JOINTS, q + 1, v, e, out=msg)
    assert same is msg and msg.position[0] == 1.0


def test_joint_state_is_reordered_by_name():
    msg = JointState()
    msg.name = list(reversed(JOINTS))
    msg.position = [4.0, 3.0, 2.0, 1.0, 0.0]
    msg.velocity = [0.0] * 5
    _, q, _, effort = joint_state_to_arrays(msg, JOINTS)
    np.testing.assert_array_equal(q, [0.0, 1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(effort, np.zeros(5))  # empty effort field


@pytest.mark.parametrize(
    ("names", "effort", "reason"),
    [
        (JOINTS[:4], [0.0] * 4, "missing"),
        (JOINTS + ("elbow",), [0.0] * 6, "unknown"),
        (JOINTS[:4] + ("knee",), [0.0] * 5, "duplicate"),
        (JOINTS, [0.0] * 4, "values for"),
        (JOINTS, [0.0, math.nan, 0.0, 0.0, 0.0], "not finite"),
        (JOINTS, [0.0, 0.0, math.inf, 0.0, 0.0], "not finite"),
        (JOINTS, [], "no effort"),
    ],
)
def test_bad_commands_are_rejected_with_the_reason(names, effort, reason):
    msg = JointState()
    msg.name = list(names)
    msg.effort = effort
    with pytest.raises(ConversionError, match=reason):
        joint_command_to_efforts(msg, JOINTS)


def test_joint_command_round_trip():
    e = np.array([0.1, -0.2, 0.3, -0.4, 0.5])
    stamp, e2 = joint_command_to_efforts(efforts_to_joint_command(42, JOINTS, e), JOINTS)
    assert stamp == 42
    np.testing.assert_array_equal(e2, e)


def test_float64_array_round_trip_and_rejections():
    e = np.array([0.1, -0.2, 0.3, -0.4, 0.5])
    np.testing.assert_array_equal(float64_array_to_efforts(efforts_to_float64_array(e), 5), e)
    with pytest.raises(ConversionError, match="values for 5"):
        float64_array_to_efforts(Float64MultiArray(data=[0.0] * 3), 5)
    with pytest.raises(ConversionError, match="not finite"):
        float64_array_to_efforts(Float64MultiArray(data=[0.0, 0.0, math.nan, 0.0, 0.0]), 5)


def test_wrench_point_pose_polygon_round_trips():
    w = np.array([1.0, -2.0, 29.5, 0.1, -0.2, 0.0])
    stamp, frame, w2 = wrench_to_array(array_to_wrench(7, "sole", w))
    assert (stamp, frame) == (7, "sole")
    np.testing.assert_array_equal(w2, w)

    stamp, frame, p = point_to_array(array_to_point(8, "sole", np.array([0.01, -0.02])))
    assert (stamp, frame) == (8, "sole")
    np.testing.assert_array_equal(p, [0.01, -0.02, 0.0])

    pos, quat = np.array([0.1, 0.2, 0.0]), np.array([0.0, 0.0, 0.0, 1.0])
    stamp, frame, pos2, quat2 = pose_to_arrays(arrays_to_pose(9, "world", pos, quat))
    assert (stamp, frame) == (9, "world")
    np.testing.assert_array_equal(pos2, pos)
    np.testing.assert_array_equal(quat2, quat)

    verts = np.array([[-0.05, -0.05], [0.1, -0.05], [0.1, 0.05], [-0.05, 0.05]])
    frame, verts2 = polygon_to_vertices(vertices_to_polygon("sole", verts))
    assert frame == "sole"
    np.testing.assert_allclose(verts2, verts, atol=1e-7)  # Point32 is float32
