"""The one CDR codec of the 1 kHz message types: messages packed from and read into numpy
without message objects (XCDR1 little endian, what rmw_fastrtps writes), for the loops'
publishers (``*_cdr``) and raw subscriptions (``*_from_cdr``, ``raw_*``).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np

from msg_tools.conversions import (
    NS_PER_S,
    ConversionError,
    _field,
    _name_index,
)

# -- pre-serialized messages for the 1 kHz publishers ----------------------------------------
#
# ``publisher.publish(bytes)`` sends CDR bytes as they are: about 2 µs, against 8-15 µs for a
# message object (rclpy converts it field by field to C and serializes it). These encoders pack
# the fixed-layout messages of the loop with one precomputed ``struct.Struct`` each (XCDR1 little
# endian, what rmw_fastrtps writes; alignment counts from the end of the 4-byte encapsulation
# header; padding bytes are zeros). Their inverse is rclpy's ``deserialize_message`` and the
# ``*_to_array(s)`` functions of msg_tools.conversions (round-trip tests in
# test/msg_tools/test_conversions_cdr.py).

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
