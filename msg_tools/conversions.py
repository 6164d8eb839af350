"""ROS message <-> numpy conversions, in pairs; each pair has a round-trip test.

Joint-indexed data is always reordered by joint name, never trusted to arrive in order. The
``fill_*`` functions write into a preallocated message (the 1 kHz loops reuse one message per
topic); the ``*_to_arrays`` functions validate and raise `ConversionError` with the reason.
Times are integer nanoseconds so that stamps pair exactly (`t_k = k * dt`).
"""

from __future__ import annotations

import struct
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


# -- pre-serialized messages for the 1 kHz publishers ----------------------------------------
#
# ``publisher.publish(bytes)`` sends CDR bytes as they are: about 2 µs, against 8-15 µs for a
# message object (rclpy converts it field by field to C and serializes it). These encoders pack
# the fixed-layout messages of the loop with one precomputed ``struct.Struct`` each (XCDR1 little
# endian, what rmw_fastrtps writes; alignment counts from the end of the 4-byte encapsulation
# header; padding bytes are zeros). Their inverse is rclpy's ``deserialize_message`` and the
# ``*_to_array(s)`` functions above (round-trip tests in test/msg_tools/test_conversions_cdr.py).

_CDR_LE = b"\x00\x01\x00\x00"
#: (kind, layout...) -> (packer, constant values after the stamp); bounded like _ORDER_CACHE.
_CDR_CACHE: dict[tuple, tuple[struct.Struct, list]] = {}


def _cdr_string(text: str, offset: int) -> tuple[str, list[bytes], int]:
    """Format, constant values and new offset of a CDR string at data offset ``offset``."""
    data = text.encode() + b"\x00"
    pad = -offset % 4
    return f"{pad}xI{len(data)}s", [len(data), data], offset + pad + 4 + len(data)


def _cdr_header(frame_id: str) -> tuple[str, list, int]:
    """std_msgs/Header after the stamp: (format incl. the stamp's ``iI``, frame_id values, end)."""
    fmt, values, end = _cdr_string(frame_id, 8)
    return "iI" + fmt, values, end


def _cached(key: tuple, build: object) -> tuple[struct.Struct, list]:
    entry = _CDR_CACHE.get(key)
    if entry is None:
        entry = build()  # type: ignore[operator]
        if len(_CDR_CACHE) < 256:
            _CDR_CACHE[key] = entry
    return entry


def _stamped_struct(frame_id: str, n_doubles: int) -> tuple[struct.Struct, list]:
    def build() -> tuple[struct.Struct, list]:
        fmt, values, end = _cdr_header(frame_id)
        return struct.Struct(f"<4s{fmt}{-end % 8}x{n_doubles}d"), values

    return _cached(("stamped", frame_id, n_doubles), build)


def _stamped_cdr(stamp_ns: int, frame_id: str, values: Sequence[float]) -> bytes:
    packer, consts = _stamped_struct(frame_id, len(values))
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    return packer.pack(_CDR_LE, sec, nsec, *consts, *values)


def wrench_stamped_cdr(stamp_ns: int, frame_id: str, wrench: np.ndarray) -> bytes:
    """geometry_msgs/WrenchStamped as CDR bytes (see `array_to_wrench`)."""
    return _stamped_cdr(stamp_ns, frame_id, np.asarray(wrench, dtype=float).tolist())


def point_stamped_cdr(stamp_ns: int, frame_id: str, xyz: np.ndarray) -> bytes:
    """geometry_msgs/PointStamped as CDR bytes; a missing z is 0 (see `array_to_point`)."""
    values = np.asarray(xyz, dtype=float).tolist()
    return _stamped_cdr(stamp_ns, frame_id, values if len(values) > 2 else [*values, 0.0])


def pose_stamped_cdr(
    stamp_ns: int, frame_id: str, position: np.ndarray, quaternion_xyzw: np.ndarray
) -> bytes:
    """geometry_msgs/PoseStamped as CDR bytes (see `arrays_to_pose`)."""
    values = np.asarray(position, dtype=float).tolist()
    values += np.asarray(quaternion_xyzw, dtype=float).tolist()
    return _stamped_cdr(stamp_ns, frame_id, values)


_CLOCK = struct.Struct("<4siI")
_BOOL = struct.Struct("<4s?3x")


def clock_cdr(stamp_ns: int) -> bytes:
    """rosgraph_msgs/Clock as CDR bytes."""
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    return _CLOCK.pack(_CDR_LE, sec, nsec)


def bool_cdr(value: bool) -> bytes:
    """std_msgs/Bool as CDR bytes."""
    return _BOOL.pack(_CDR_LE, bool(value))


def _joint_state_struct(
    joint_names: tuple[str, ...], frame_id: str, sizes: tuple[int, int, int]
) -> tuple[struct.Struct, list]:
    return _cached(("joint_state", joint_names, frame_id, sizes),
                   lambda: _joint_state_layout(joint_names, frame_id, sizes))  # fmt: skip


def _joint_state_layout(
    joint_names: tuple[str, ...], frame_id: str, sizes: tuple[int, int, int]
) -> tuple[struct.Struct, list]:
    fmt, consts, offset = _cdr_header(frame_id)
    parts = [fmt]
    pad = -offset % 4
    parts.append(f"{pad}xI")
    consts.append(len(joint_names))
    offset += pad + 4
    for name in joint_names:
        f, v, offset = _cdr_string(name, offset)
        parts.append(f)
        consts += v
    for size in sizes:  # position, velocity, effort: count (given at pack time), doubles
        pad = -offset % 4
        parts.append(f"{pad}xI")
        offset += pad + 4
        if size:
            pad = -offset % 8
            parts.append(f"{pad}x{size}d")
            offset += pad + 8 * size
    return struct.Struct("<4s" + "".join(parts)), consts


def joint_state_cdr(
    stamp_ns: int,
    joint_names: Sequence[str],
    position: np.ndarray | None = None,
    velocity: np.ndarray | None = None,
    effort: np.ndarray | None = None,
    frame_id: str = "",
) -> bytes:
    """sensor_msgs/JointState as CDR bytes; ``None`` fields are empty (a command: name + effort).

    Arrays are float64 numpy arrays (n,); ``joint_names`` is best given as a tuple (the layout
    is cached per names, frame and sizes).

    See `arrays_to_joint_state` and `efforts_to_joint_command`; the inverse is
    `joint_state_to_arrays` / `joint_command_to_efforts` of the deserialized message.
    """
    p = [] if position is None else position.tolist()
    v = [] if velocity is None else velocity.tolist()
    e = [] if effort is None else effort.tolist()
    sizes = (len(p), len(v), len(e))
    names = joint_names if isinstance(joint_names, tuple) else tuple(joint_names)
    packer, consts = _joint_state_struct(names, frame_id, sizes)
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    return packer.pack(_CDR_LE, sec, nsec, *consts, sizes[0], *p, sizes[1], *v, sizes[2], *e)


def _cdr_header_from(data: bytes) -> tuple[int, str, int]:
    """(stamp [ns], frame_id, offset after the header) of a little-endian CDR stamped message."""
    if len(data) < 16 or data[:2] != b"\x00\x01":
        raise ConversionError(f"not little-endian CDR ({len(data)} bytes, header {data[:4]!r})")
    sec, nsec, size = struct.unpack_from("<iII", data, 4)
    end = 16 + size
    if size < 1 or end > len(data):
        raise ConversionError(f"frame_id of {size} bytes in a {len(data)}-byte message")
    frame = data[16 : end - 1].decode(errors="replace")
    return sec * NS_PER_S + nsec, frame, end


def _doubles_from(data: bytes, offset: int, count: int) -> np.ndarray:
    offset += -(offset - 4) % 8  # doubles align to 8 from the end of the encapsulation header
    if offset + 8 * count > len(data):
        raise ConversionError(f"{len(data)}-byte message too short for {count} doubles")
    return np.array(struct.unpack_from(f"<{count}d", data, offset))


def wrench_stamped_from_cdr(data: bytes) -> tuple[int, str, np.ndarray]:
    """CDR bytes of a WrenchStamped (a ``raw=True`` subscription) -> (stamp [ns], frame_id,
    [fx, fy, fz, mx, my, mz]): `wrench_to_array` without deserializing.

    Raises:
        ConversionError: not a little-endian CDR WrenchStamped (too short, bad string).
    """
    stamp, frame, offset = _cdr_header_from(data)
    return stamp, frame, _doubles_from(data, offset, 6)


def pose_stamped_from_cdr(data: bytes) -> tuple[int, str, np.ndarray, np.ndarray]:
    """CDR bytes of a PoseStamped -> (stamp [ns], frame_id, position, quaternion [x, y, z, w]):
    `pose_to_arrays` without deserializing.

    Raises:
        ConversionError: not a little-endian CDR PoseStamped.
    """
    stamp, frame, offset = _cdr_header_from(data)
    values = _doubles_from(data, offset, 7)
    return stamp, frame, values[:3], values[3:]


def point_stamped_from_cdr(data: bytes) -> tuple[int, str, np.ndarray]:
    """CDR bytes of a PointStamped -> (stamp [ns], frame_id, [x, y, z] [m]): `point_to_array`
    without deserializing.

    Raises:
        ConversionError: not a little-endian CDR PointStamped.
    """
    stamp, frame, offset = _cdr_header_from(data)
    return stamp, frame, _doubles_from(data, offset, 3)


def clock_from_cdr(data: bytes) -> int:
    """CDR bytes of a rosgraph_msgs/Clock -> its time [ns] (the inverse of `clock_cdr`).

    Raises:
        ConversionError: not a little-endian CDR Clock.
    """
    if len(data) < 12 or data[:2] != b"\x00\x01":
        raise ConversionError(f"not a little-endian CDR Clock ({len(data)} bytes)")
    sec, nsec = struct.unpack_from("<iI", data, 4)
    return sec * NS_PER_S + nsec


def bool_from_cdr(data: bytes) -> bool:
    """CDR bytes of a std_msgs/Bool -> its value (the inverse of `bool_cdr`).

    Raises:
        ConversionError: not a little-endian CDR Bool.
    """
    if len(data) < 5 or data[:2] != b"\x00\x01":
        raise ConversionError(f"not a little-endian CDR Bool ({len(data)} bytes)")
    return data[4] != 0


def _names_from(data: bytes, offset: int) -> tuple[tuple[str, ...], int]:
    """CDR string[] at ``offset`` -> (names, offset after)."""
    offset += -(offset - 4) % 4
    if offset + 4 > len(data):
        raise ConversionError(f"{len(data)}-byte message too short for a name list")
    (count,) = struct.unpack_from("<I", data, offset)
    offset += 4
    names = []
    for _ in range(count):
        offset += -(offset - 4) % 4
        if offset + 4 > len(data):
            raise ConversionError(f"{len(data)}-byte message too short for {count} names")
        (size,) = struct.unpack_from("<I", data, offset)
        end = offset + 4 + size
        if size < 1 or end > len(data):
            raise ConversionError(f"a name of {size} bytes in a {len(data)}-byte message")
        names.append(data[offset + 4 : end - 1].decode(errors="replace"))
        offset = end
    return tuple(names), offset


def _sequence_from(data: bytes, offset: int) -> tuple[np.ndarray, int]:
    """CDR float64[] at ``offset`` -> (values (read-only view), offset after)."""
    offset += -(offset - 4) % 4
    if offset + 4 > len(data):
        raise ConversionError(f"{len(data)}-byte message too short for a float64[]")
    (count,) = struct.unpack_from("<I", data, offset)
    offset += 4
    if count == 0:
        return np.zeros(0), offset
    offset += -(offset - 4) % 8
    end = offset + 8 * count
    if end > len(data):
        raise ConversionError(f"{len(data)}-byte message too short for {count} doubles")
    return np.frombuffer(data, dtype="<f8", count=count, offset=offset), end


def joint_state_from_cdr(data: bytes) -> tuple[int, tuple[str, ...], np.ndarray, np.ndarray,
                                                np.ndarray]:  # fmt: skip
    """CDR bytes of a JointState (a ``raw=True`` subscription) -> (stamp [ns], names, position,
    velocity, effort) as sent, unvalidated (see `raw_joint_state_to_arrays`).

    Raises:
        ConversionError: not a little-endian CDR JointState.
    """
    stamp, _, offset = _cdr_header_from(data)
    names, offset = _names_from(data, offset)
    position, offset = _sequence_from(data, offset)
    velocity, offset = _sequence_from(data, offset)
    effort, _ = _sequence_from(data, offset)
    return stamp, names, position, velocity, effort


def raw_joint_state_to_arrays(
    data: bytes, joint_names: Sequence[str]
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """`joint_state_to_arrays` of the CDR bytes of a JointState, without deserializing.

    Raises:
        ConversionError: as `joint_state_to_arrays`, or not a CDR JointState.
    """
    stamp, names, position, velocity, effort = joint_state_from_cdr(data)
    order = _name_index(names, joint_names)
    n = len(names)
    q = _field(position, order, n, "position")
    v = _field(velocity, order, n, "velocity")
    e = _field(effort, order, n, "effort") if len(effort) else np.zeros(len(order))
    return stamp, q, v, e


def raw_joint_command_to_efforts(data: bytes, joint_names: Sequence[str]) -> tuple[int, np.ndarray]:
    """`joint_command_to_efforts` of the CDR bytes of a name + effort JointState.

    Raises:
        ConversionError: as `joint_command_to_efforts`, or not a CDR JointState.
    """
    stamp, names, _, _, effort = joint_state_from_cdr(data)
    order = _name_index(names, joint_names)
    if len(effort) == 0:
        raise ConversionError("command has no effort values")
    return stamp, _field(effort, order, len(names), "effort")


def stamp_from_cdr(data: bytes) -> int:
    """The header stamp [ns] of the CDR bytes of any stamped message (the header comes first).

    Raises:
        ConversionError: not a little-endian CDR stamped message.
    """
    return _cdr_header_from(data)[0]
