"""ROS message <-> numpy conversions, in pairs; each pair has a round-trip test.

Joint-indexed data is always reordered by joint name, never trusted to arrive in order. The
``fill_*`` functions write into a preallocated message (the 1 kHz loops reuse one message per
topic); the ``*_to_arrays`` functions validate and raise `ConversionError` with the reason.
Times are integer nanoseconds so that stamps pair exactly (`t_k = k * dt`).
"""

from __future__ import annotations

from array import array
from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point32, PointStamped, PolygonStamped, PoseStamped, WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from msg_tools.errors import ApcError

NS_PER_S = 1_000_000_000


class ConversionError(ApcError, ValueError):
    """A message cannot be turned into arrays (wrong names, lengths, non-finite values)."""


def stamp_to_ns(stamp: Time) -> int:
    """ROS time -> integer nanoseconds."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def ns_to_stamp(ns: int, out: Time | None = None) -> Time:
    """Integer nanoseconds -> ROS time (filled in place when ``out`` is given)."""
    out = Time() if out is None else out
    out.sec, out.nanosec = divmod(int(ns), NS_PER_S)
    return out


def seconds_to_ns(t: float) -> int:
    """Seconds -> integer nanoseconds, rounded (1 ms steps map to exact values)."""
    return round(t * NS_PER_S)


def _doubles(values: np.ndarray | Sequence[float]) -> array:
    # array('d') is what rosidl stores: assigning it skips the per-element type check.
    return array("d", np.asarray(values, dtype=float).tobytes())


_ORDER_CACHE: dict[tuple[tuple[str, ...], tuple[str, ...]], list[int]] = {}


def _name_index(names: Sequence[str], joint_names: Sequence[str]) -> list[int]:
    # Senders keep their order: the validated order is computed once per (names, joints) pair.
    key = (tuple(names), tuple(joint_names))
    order = _ORDER_CACHE.get(key)
    if order is None:
        order = _validated_order(*key)
        if len(_ORDER_CACHE) < 64:  # bounded: a fuzzer must not grow it without limit
            _ORDER_CACHE[key] = order
    return order


def _validated_order(names: Sequence[str], joint_names: Sequence[str]) -> list[int]:
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if list(names).count(n) > 1})
        raise ConversionError(f"duplicate joint names: {dup}")
    lookup = {n: i for i, n in enumerate(names)}
    missing = [j for j in joint_names if j not in lookup]
    if missing:
        raise ConversionError(f"missing joints {missing}; got {list(names)}")
    unknown = [n for n in names if n not in set(joint_names)]
    if unknown:
        raise ConversionError(f"unknown joints {unknown}; expected {list(joint_names)}")
    return [lookup[j] for j in joint_names]


def _field(values: Sequence[float], order: list[int], n_names: int, what: str) -> np.ndarray:
    if len(values) != n_names:
        raise ConversionError(f"{what} has {len(values)} values for {n_names} names")
    # rosidl stores float64[] as array('d'): frombuffer views it without a Python-level copy.
    raw = np.frombuffer(values, dtype=float) if isinstance(values, array) else np.asarray(
        values, dtype=float)
    out = raw[order]
    if not np.isfinite(out).all():
        raise ConversionError(f"{what} is not finite: {out.tolist()}")
    return out


def joint_state_to_arrays(
    msg: JointState, joint_names: Sequence[str]
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """JointState -> (stamp [ns], q [rad], v [rad/s], effort [N·m]) in ``joint_names`` order.

    An empty effort field gives zeros.

    Raises:
        ConversionError: duplicate, missing or unknown names, wrong lengths, non-finite values.
    """
    order = _name_index(msg.name, joint_names)
    n = len(msg.name)
    q = _field(msg.position, order, n, "position")
    v = _field(msg.velocity, order, n, "velocity")
    effort = _field(msg.effort, order, n, "effort") if len(msg.effort) else np.zeros(len(order))
    return stamp_to_ns(msg.header.stamp), q, v, effort


def arrays_to_joint_state(
    stamp_ns: int,
    joint_names: Sequence[str],
    q: np.ndarray,
    v: np.ndarray,
    effort: np.ndarray | None = None,
    out: JointState | None = None,
) -> JointState:
    """Arrays -> JointState (filled in place when ``out`` is given; names set once)."""
    msg = JointState() if out is None else out
    ns_to_stamp(stamp_ns, msg.header.stamp)
    if list(msg.name) != list(joint_names):
        msg.name = list(joint_names)
    msg.position = _doubles(q)
    msg.velocity = _doubles(v)
    msg.effort = _doubles(effort) if effort is not None else array("d")
    return msg


def joint_command_to_efforts(msg: JointState, joint_names: Sequence[str]) -> tuple[int, np.ndarray]:
    """A name + effort JointState command -> (stamp [ns], effort [N·m]) in ``joint_names`` order.

    Raises:
        ConversionError: as `joint_state_to_arrays`, or no effort field.
    """
    order = _name_index(msg.name, joint_names)
    if len(msg.effort) == 0:
        raise ConversionError("command has no effort values")
    return stamp_to_ns(msg.header.stamp), _field(msg.effort, order, len(msg.name), "effort")


def efforts_to_joint_command(
    stamp_ns: int, joint_names: Sequence[str], effort: np.ndarray, out: JointState | None = None
) -> JointState:
    """Effort [N·m] -> a name + effort JointState command (position/velocity left empty)."""
    msg = JointState() if out is None else out
    ns_to_stamp(stamp_ns, msg.header.stamp)
    if list(msg.name) != list(joint_names):
        msg.name = list(joint_names)
    msg.effort = _doubles(effort)
    return msg


def float64_array_to_efforts(msg: Float64MultiArray, n_joints: int) -> np.ndarray:
    """ros2_control style effort command (ordered by the ``joints`` parameter) -> effort [N·m].

    Raises:
        ConversionError: wrong length or non-finite values.
    """
    if len(msg.data) != n_joints:
        raise ConversionError(f"command has {len(msg.data)} values for {n_joints} joints")
    out = np.asarray(msg.data, dtype=float)
    if not np.all(np.isfinite(out)):
        raise ConversionError(f"command is not finite: {out.tolist()}")
    return out


def efforts_to_float64_array(effort: np.ndarray) -> Float64MultiArray:
    """Effort [N·m] -> Float64MultiArray."""
    msg = Float64MultiArray()
    msg.data = _doubles(effort)
    return msg


def wrench_to_array(msg: WrenchStamped) -> tuple[int, str, np.ndarray]:
    """WrenchStamped -> (stamp [ns], frame_id, [fx, fy, fz, mx, my, mz] [N, N·m])."""
    f, m = msg.wrench.force, msg.wrench.torque
    return (
        stamp_to_ns(msg.header.stamp),
        msg.header.frame_id,
        np.array([f.x, f.y, f.z, m.x, m.y, m.z]),
    )


def array_to_wrench(
    stamp_ns: int, frame_id: str, wrench: np.ndarray, out: WrenchStamped | None = None
) -> WrenchStamped:
    """[fx, fy, fz, mx, my, mz] [N, N·m] -> WrenchStamped (filled in place when ``out`` given)."""
    msg = WrenchStamped() if out is None else out
    ns_to_stamp(stamp_ns, msg.header.stamp)
    msg.header.frame_id = frame_id
    f, m = msg.wrench.force, msg.wrench.torque
    f.x, f.y, f.z, m.x, m.y, m.z = (float(w) for w in wrench)
    return msg


def point_to_array(msg: PointStamped) -> tuple[int, str, np.ndarray]:
    """PointStamped -> (stamp [ns], frame_id, [x, y, z] [m])."""
    p = msg.point
    return stamp_to_ns(msg.header.stamp), msg.header.frame_id, np.array([p.x, p.y, p.z])


def array_to_point(
    stamp_ns: int, frame_id: str, xyz: np.ndarray, out: PointStamped | None = None
) -> PointStamped:
    """[x, y(, z)] [m] -> PointStamped; a missing z is 0 (a ZMP lies on the ground)."""
    msg = PointStamped() if out is None else out
    ns_to_stamp(stamp_ns, msg.header.stamp)
    msg.header.frame_id = frame_id
    msg.point.x = float(xyz[0])
    msg.point.y = float(xyz[1])
    msg.point.z = float(xyz[2]) if len(xyz) > 2 else 0.0
    return msg


def pose_to_arrays(msg: PoseStamped) -> tuple[int, str, np.ndarray, np.ndarray]:
    """PoseStamped -> (stamp [ns], frame_id, position [m], quaternion [x, y, z, w])."""
    p, o = msg.pose.position, msg.pose.orientation
    return (
        stamp_to_ns(msg.header.stamp),
        msg.header.frame_id,
        np.array([p.x, p.y, p.z]),
        np.array([o.x, o.y, o.z, o.w]),
    )


def arrays_to_pose(
    stamp_ns: int,
    frame_id: str,
    position: np.ndarray,
    quaternion_xyzw: np.ndarray,
    out: PoseStamped | None = None,
) -> PoseStamped:
    """Position [m] and quaternion [x, y, z, w] -> PoseStamped."""
    msg = PoseStamped() if out is None else out
    ns_to_stamp(stamp_ns, msg.header.stamp)
    msg.header.frame_id = frame_id
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = (float(x) for x in position)
    o.x, o.y, o.z, o.w = (float(x) for x in quaternion_xyzw)
    return msg


def polygon_to_vertices(msg: PolygonStamped) -> tuple[str, np.ndarray]:
    """PolygonStamped -> (frame_id, vertices (k, 2) [m])."""
    return msg.header.frame_id, np.array([[p.x, p.y] for p in msg.polygon.points])


def vertices_to_polygon(frame_id: str, vertices: np.ndarray, stamp_ns: int = 0) -> PolygonStamped:
    """Vertices (k, 2) [m] -> PolygonStamped (z = 0)."""
    msg = PolygonStamped()
    ns_to_stamp(stamp_ns, msg.header.stamp)
    msg.header.frame_id = frame_id
    msg.polygon.points = [Point32(x=float(x), y=float(y), z=0.0) for x, y in vertices]
    return msg
