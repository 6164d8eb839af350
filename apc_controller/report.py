"""apc_report: one run (a bag) -> ``metrics.json``, the paper's Fig. 8-11 rebuilt, a text summary.

    apc_report BAG [-o DIR] [--effort-limit N·m] [--fall-tilt-deg DEG] [--no-figures]

``BAG`` is a rosbag2 directory (ours or ``ros2 bag record -s mcap``'s, also one left by a killed
recorder) or an MCAP file; ``DIR`` defaults to the folder that holds the bag (the layout of
``apc_bringup``: ``DIR/bag``, ``DIR/metrics.json``, ``DIR/fig*.png``). No rclpy: the bag is read
with `msg_tools.bag.BagReader` (mcap + rosbags).

Time base: the header stamps (sim time) everywhere, never the log (receive) times, except for
``/apc/active`` (std_msgs/Bool, no stamp): each one takes the stamp of the controller message
received closest to it (``/joint_commands``, else ``/apc/zmp``...), which the controller publishes
in the same step. ``/apc/reference`` and ``/joint_commands`` pair with ``/joint_states`` by stamp.

Metrics (``null`` with a note in ``notes`` when the topic they need is missing):

- ``duration_s``: last minus first ``/joint_states`` stamp; ``steps``: distinct stamps.
- ``fell``: the sim's /diagnostics say ``fallen`` (true) or the foot tilt (from
  ``/sim/foot_pose``) exceeds ``--fall-tilt-deg`` (15°); ``fall_time_s``: the sim's ``fall_time``
  if it reports one, else the first stamp above the tilt threshold (``fall_source`` says which).
- ``max_tracking_error_rad`` / ``_joint`` / ``_time_s``, ``rms_tracking_error_rad``: |q - q_r|
  over the steps with both a state and a reference (RMS over steps and joints).
- ``zmp_inside_fraction``: ``/apc/zmp`` samples inside (or on) the ``/apc/support_polygon``.
- ``apc_active_fraction``, ``apc_activations``: ``[start_s, end_s]`` per run of active steps,
  the end being the end of the last active step (its stamp + dt).
- ``max_abs_torque_nm``, ``saturated_fraction``: from ``/joint_commands``; a step is saturated
  when any joint is within 1e-6 N·m of its limit (``--effort-limit``, else the URDF's
  ``<limit effort>`` from ``/robot_description``, else 2 N·m).
- ``max_foot_tilt_deg``; ``pushes``: ``{start_s, duration_s, link, force}`` per run of steps with
  the same non-zero ``/sim/applied_wrench`` (frame_id = link, force [N] in world axes);
  overlapping pushes on several links show as separate runs.
- ``real_time_factor``: sim time span / log time span of ``/joint_states``.
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from apc_controller.errors import ApcError

NS = 1_000_000_000
DEFAULT_EFFORT_LIMIT = 2.0  # [N·m], the paper's servo limit
DEFAULT_FALL_TILT_DEG = 15.0
SATURATION_TOL = 1e-6  # [N·m]
PACKAGE_JOINTS = ("ankle_roll", "ankle_pitch", "knee", "hip_pitch", "hip_roll")
FIGURES = (
    "fig8_joint_tracking.png",
    "fig9_tracking_error.png",
    "fig10_zmp.png",
    "fig11_torques.png",
)
RUN_FILE = "run.npz"  # the series of a report, for compare_runs

TOPICS = (
    "/joint_states",
    "/apc/reference",
    "/joint_commands",
    "/apc/zmp",
    "/apc/zmp_model",
    "/apc/active",
    "/apc/support_polygon",
    "/sim/foot_pose",
    "/sim/applied_wrench",
    "/robot_description",
    "/diagnostics",
)
# Controller topics published in the same step as /apc/active, in order of preference.
_ACTIVE_CLOCKS = ("/joint_commands", "/apc/zmp", "/apc/zmp_model", "/apc/reference")


class ReportError(ApcError):
    """The input cannot be reported on (not a bag, no /joint_states ...); says why."""


# --------------------------------------------------------------------------- the run's series


@dataclass
class RunData:
    """The series of one run on sim time, as the report uses them.

    Attributes:
        source: where it came from (bag path or "offline ...").
        joints: joint names, the column order of every (., n) array.
        dt: step [s] (median stamp difference of the states).
        t: (N,) state stamps [s], sorted, distinct.
        q: (N, n) joint positions [rad].
        q_ref: (N, n) reference paired by stamp [rad] (NaN where none).
        t_cmd, tau: (M,), (M, n) commanded torques [N·m] by stamp.
        t_zmp, zmp: (K,), (K, 2) measured ZMP [m] in the sole frame.
        t_zmp_model, zmp_model: model ZMP [m].
        t_active, active: (A,), (A,) bool, projection active per step.
        t_tilt, tilt: (P,) foot tilt [rad].
        polygon: (V, 2) support polygon vertices [m] (sole frame) or None.
        t_push, push_force, push_link: per applied-wrench message: stamp [s], force (3,) [N]
            world, link ('' or 'world' = none).
        effort_limits: (n,) [N·m]; effort_limit_source: where they came from.
        diag_fallen: True/False if some /diagnostics said, None if none did.
        diag_fall_time: [s] reported fall time or None.
        wall_span: log-time span of the states [s] or None.
        topics: message count per topic in the source.
        notes: what was missing or odd.
    """

    source: str
    joints: tuple[str, ...]
    dt: float
    t: np.ndarray
    q: np.ndarray
    q_ref: np.ndarray | None = None
    t_cmd: np.ndarray | None = None
    tau: np.ndarray | None = None
    t_zmp: np.ndarray | None = None
    zmp: np.ndarray | None = None
    t_zmp_model: np.ndarray | None = None
    zmp_model: np.ndarray | None = None
    t_active: np.ndarray | None = None
    active: np.ndarray | None = None
    t_tilt: np.ndarray | None = None
    tilt: np.ndarray | None = None
    polygon: np.ndarray | None = None
    t_push: np.ndarray | None = None
    push_force: np.ndarray | None = None
    push_link: list[str] | None = None
    effort_limits: np.ndarray | None = None
    effort_limit_source: str = "default"
    diag_fallen: bool | None = None
    diag_fall_time: float | None = None
    wall_span: float | None = None
    topics: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    _ARRAYS = ("t", "q", "q_ref", "t_cmd", "tau", "t_zmp", "zmp", "t_zmp_model", "zmp_model",
               "t_active", "active", "t_tilt", "tilt", "polygon", "t_push", "push_force",
               "effort_limits")  # fmt: skip

    def save(self, path: Path) -> None:
        """Write the series to an ``.npz`` (what `compare_runs` reads back)."""
        arrays = {k: getattr(self, k) for k in self._ARRAYS if getattr(self, k) is not None}
        meta = {
            "source": self.source,
            "joints": list(self.joints),
            "dt": self.dt,
            "push_link": self.push_link,
            "effort_limit_source": self.effort_limit_source,
            "diag_fallen": self.diag_fallen,
            "diag_fall_time": self.diag_fall_time,
            "wall_span": self.wall_span,
            "topics": self.topics,
            "notes": self.notes,
        }
        np.savez_compressed(path, meta=np.array(json.dumps(meta)), **arrays)

    @classmethod
    def load(cls, path: Path) -> RunData:
        """Read what `save` wrote.

        Raises:
            ReportError: not such a file.
        """
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
                arrays = {k: data[k] for k in cls._ARRAYS if k in data.files}
        except (OSError, KeyError, ValueError) as exc:
            raise ReportError(f"{path} is not a run file written by apc_report: {exc}") from exc
        meta["joints"] = tuple(meta["joints"])
        return cls(**meta, **arrays)


# ---- fast CDR decoding of the 1 kHz types (rosbags' generic decoder costs ~40 us a message)


class _Stamp(NamedTuple):
    sec: int
    nanosec: int


class _Header(NamedTuple):
    stamp: _Stamp
    frame_id: str


class _Xyz(NamedTuple):
    x: float
    y: float
    z: float


class _Xyzw(NamedTuple):
    x: float
    y: float
    z: float
    w: float


class _JointState(NamedTuple):
    header: _Header
    name: list[str]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


class _PointStamped(NamedTuple):
    header: _Header
    point: _Xyz


class _Pose(NamedTuple):
    position: _Xyz
    orientation: _Xyzw


class _PoseStamped(NamedTuple):
    header: _Header
    pose: _Pose


class _Wrench(NamedTuple):
    force: _Xyz
    torque: _Xyz


class _WrenchStamped(NamedTuple):
    header: _Header
    wrench: _Wrench


class _Bool(NamedTuple):
    data: bool


_HEAD = struct.Struct("<iII")


def _align(pos: int, n: int) -> int:
    # CDR aligns relative to the byte after the 4-byte encapsulation header
    return 4 + (pos - 4 + n - 1) // n * n


def _cdr_header(buf: bytes) -> tuple[_Header, int]:
    sec, nanosec, length = _HEAD.unpack_from(buf, 4)
    frame = buf[16 : 16 + length - 1].decode()
    return _Header(_Stamp(sec, nanosec), frame), 16 + length


def _cdr_doubles(buf: bytes, pos: int, count: int) -> tuple[tuple[float, ...], int]:
    pos = _align(pos, 8)
    return struct.unpack_from(f"<{count}d", buf, pos), pos + 8 * count


def _cdr_double_seq(buf: bytes, pos: int) -> tuple[np.ndarray, int]:
    pos = _align(pos, 4)
    (n,) = struct.unpack_from("<I", buf, pos)
    pos = _align(pos + 4, 8) if n else pos + 4
    return np.frombuffer(buf, dtype="<f8", count=n, offset=pos), pos + 8 * n


def _dec_joint_state(buf: bytes) -> _JointState:
    header, pos = _cdr_header(buf)
    pos = _align(pos, 4)
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    names = []
    for _ in range(n):
        pos = _align(pos, 4)
        (length,) = struct.unpack_from("<I", buf, pos)
        names.append(buf[pos + 4 : pos + 3 + length].decode())
        pos += 4 + length
    position, pos = _cdr_double_seq(buf, pos)
    velocity, pos = _cdr_double_seq(buf, pos)
    effort, pos = _cdr_double_seq(buf, pos)
    return _JointState(header, names, position, velocity, effort)


def _dec_point_stamped(buf: bytes) -> _PointStamped:
    header, pos = _cdr_header(buf)
    values, _ = _cdr_doubles(buf, pos, 3)
    return _PointStamped(header, _Xyz(*values))


def _dec_pose_stamped(buf: bytes) -> _PoseStamped:
    header, pos = _cdr_header(buf)
    v, _ = _cdr_doubles(buf, pos, 7)
    return _PoseStamped(header, _Pose(_Xyz(*v[:3]), _Xyzw(*v[3:])))


def _dec_wrench_stamped(buf: bytes) -> _WrenchStamped:
    header, pos = _cdr_header(buf)
    v, _ = _cdr_doubles(buf, pos, 6)
    return _WrenchStamped(header, _Wrench(_Xyz(*v[:3]), _Xyz(*v[3:])))


def _dec_bool(buf: bytes) -> _Bool:
    return _Bool(buf[4] != 0)


FAST_DECODERS: dict[str, Any] = {
    "sensor_msgs/msg/JointState": _dec_joint_state,
    "geometry_msgs/msg/PointStamped": _dec_point_stamped,
    "geometry_msgs/msg/PoseStamped": _dec_pose_stamped,
    "geometry_msgs/msg/WrenchStamped": _dec_wrench_stamped,
    "std_msgs/msg/Bool": _dec_bool,
}


def _read_topics(bag: Any, topics: Sequence[str]) -> dict[str, list[tuple[int, Any]]]:
    """Decoded messages per topic, the 1 kHz types by the fast decoders (little-endian CDR),
    anything else (or anything they cannot parse) by rosbags."""
    out: dict[str, list[tuple[int, Any]]] = {t: [] for t in topics}
    for raw in bag.messages(topics):
        fast = FAST_DECODERS.get(raw.msgtype)
        msg = None
        if fast is not None and raw.data[:2] == b"\x00\x01":
            try:
                msg = fast(raw.data)
            except (struct.error, UnicodeDecodeError, ValueError):
                msg = None
        if msg is None:
            msg = bag.deserialize(raw)
        out[raw.topic].append((raw.log_time_ns, msg))
    return out


def _stamp_ns(msg: Any) -> int:
    stamp = msg.header.stamp
    return int(stamp.sec) * NS + int(stamp.nanosec)


def _by_stamp(items: list[tuple[int, Any]]) -> tuple[np.ndarray, list[Any]]:
    """Messages keyed by header stamp: (stamps [ns] sorted, messages), the last one per stamp."""
    table: dict[int, Any] = {}
    for _, msg in items:
        table[_stamp_ns(msg)] = msg
    keys = sorted(table)
    return np.array(keys, dtype=np.int64), [table[k] for k in keys]


def _reorder(names: Sequence[str], joints: Sequence[str]) -> list[int] | None:
    lookup = {n: i for i, n in enumerate(names)}
    if any(j not in lookup for j in joints):
        return None
    return [lookup[j] for j in joints]


def _joint_rows(
    msgs: list[Any], joints: Sequence[str], fieldname: str
) -> tuple[np.ndarray, np.ndarray]:
    """(ok mask, values (len(msgs), n)) of one JointState array field, reordered by name."""
    out = np.full((len(msgs), len(joints)), np.nan)
    ok = np.zeros(len(msgs), dtype=bool)
    cache: dict[tuple[str, ...], list[int] | None] = {}
    for i, msg in enumerate(msgs):
        names = tuple(msg.name)
        if names not in cache:
            cache[names] = _reorder(names, joints)
        order = cache[names]
        values = getattr(msg, fieldname)
        if order is None or len(values) != len(names):
            continue
        out[i] = np.asarray(values, dtype=float)[order]
        ok[i] = True
    return ok, out


def _effort_limits_from_urdf(text: str, joints: Sequence[str]) -> dict[str, float]:
    try:
        root = ET.fromstring(text)
    except ET.ParseError:
        return {}
    limits = {}
    for joint in root.iter("joint"):
        limit = joint.find("limit")
        if limit is not None and joint.get("name") in joints and limit.get("effort"):
            try:
                limits[joint.get("name")] = float(limit.get("effort"))
            except ValueError:
                continue
    return limits


def _tilt(quaternions: np.ndarray) -> np.ndarray:
    """Angle between the sole's z axis and world z [rad] of (P, 4) [x, y, z, w] quaternions."""
    qn = quaternions / np.linalg.norm(quaternions, axis=1, keepdims=True)
    r22 = 1.0 - 2.0 * (qn[:, 0] ** 2 + qn[:, 1] ** 2)
    return np.arccos(np.clip(r22, -1.0, 1.0))


def _parse_bool(value: str) -> bool | None:
    v = value.strip().lower()
    if v in ("true", "1", "yes"):
        return True
    if v in ("false", "0", "no"):
        return False
    return None


def _nearest(sorted_keys: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Index of the nearest element of ``sorted_keys`` for each of ``values``."""
    idx = np.clip(np.searchsorted(sorted_keys, values), 1, len(sorted_keys) - 1)
    left, right = sorted_keys[idx - 1], sorted_keys[idx]
    return np.where(values - left <= right - values, idx - 1, idx)


def load_bag(path: str | Path, effort_limit: float | None = None) -> RunData:
    """Read the series of a run from a bag.

    Args:
        path: rosbag2 directory or MCAP file.
        effort_limit: overrides the limits of the URDF [N·m].

    Raises:
        ReportError: not a bag, unreadable, or no usable /joint_states.
    """
    from msg_tools.bag import BagError, BagReader

    path = Path(path)
    try:
        with BagReader(path) as bag:
            notes = list(bag.notes)
            topics = {name: info.message_count for name, info in bag.topics.items()}
            wanted = [t for t in TOPICS if topics.get(t)]
            if "/joint_states" not in wanted:
                present = ", ".join(sorted(topics)) or "none"
                raise ReportError(
                    f"{path} has no /joint_states messages, so it is not a run of this package "
                    f"(topics: {present})"
                )
            data = _read_topics(bag, wanted)
    except BagError as exc:
        raise ReportError(str(exc)) from exc

    # states: the time base
    js_log = np.array([log for log, _ in data["/joint_states"]], dtype=np.int64)
    js_ns, js_msgs = _by_stamp(data["/joint_states"])
    names = tuple(js_msgs[0].name)
    joints = PACKAGE_JOINTS if set(names) == set(PACKAGE_JOINTS) else names
    ok, q = _joint_rows(js_msgs, joints, "position")
    if not ok.any():
        raise ReportError(f"{path}: no /joint_states message has positions for {list(joints)}")
    if not ok.all():
        notes.append(f"{int((~ok).sum())} /joint_states messages with other joints left out")
    js_ns, q = js_ns[ok], q[ok]
    t = js_ns / NS
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.001
    # Wall span: from the last receipt of the first state (the sim re-sends state 0 until the
    # controller answers) to the first receipt of the last one.
    js_all = np.array([_stamp_ns(m) for _, m in data["/joint_states"]], dtype=np.int64)
    wall_span = None
    if len(js_ns) > 1:
        first = js_log[js_all == js_ns[0]].max()
        last = js_log[js_all == js_ns[-1]].min()
        wall_span = float(last - first) / NS if last > first else None
    run = RunData(str(path), tuple(joints), dt, t, q, topics=topics, notes=notes)
    run.wall_span = wall_span

    def missing(topic: str, what: str) -> None:
        run.notes.append(f"no {topic} messages: {what}")

    # reference paired by stamp
    if "/apc/reference" in data:
        ref_ns, ref_msgs = _by_stamp(data["/apc/reference"])
        ok_ref, ref = _joint_rows(ref_msgs, joints, "position")
        row = {int(ns): i for i, ns in enumerate(ref_ns) if ok_ref[i]}
        q_ref = np.full_like(q, np.nan)
        for i, ns in enumerate(js_ns):
            j = row.get(int(ns))
            if j is not None:
                q_ref[i] = ref[j]
        run.q_ref = q_ref
        unpaired = int(np.isnan(q_ref[:, 0]).sum())
        if unpaired:
            run.notes.append(f"{unpaired} states have no /apc/reference with their stamp")
    else:
        missing("/apc/reference", "tracking error metrics are null")

    if "/joint_commands" in data:
        cmd_ns, cmd_msgs = _by_stamp(data["/joint_commands"])
        ok_cmd, tau = _joint_rows(cmd_msgs, joints, "effort")
        run.t_cmd, run.tau = cmd_ns[ok_cmd] / NS, tau[ok_cmd]
    else:
        missing("/joint_commands", "torque metrics are null")

    for topic, attr in (("/apc/zmp", "zmp"), ("/apc/zmp_model", "zmp_model")):
        if topic in data:
            ns, msgs = _by_stamp(data[topic])
            setattr(run, "t_" + attr, ns / NS)
            setattr(run, attr, np.array([[m.point.x, m.point.y] for m in msgs]).reshape(-1, 2))
        elif topic == "/apc/zmp":
            missing(topic, "zmp_inside_fraction is null")

    if "/apc/active" in data:
        clock_topic = next((c for c in _ACTIVE_CLOCKS if c in data), "/joint_states")
        clock_log = np.array([log for log, _ in data[clock_topic]], dtype=np.int64)
        clock_ns = np.array([_stamp_ns(m) for _, m in data[clock_topic]], dtype=np.int64)
        order = np.argsort(clock_log, kind="stable")
        clock_log, clock_ns = clock_log[order], clock_ns[order]
        act_log = np.array([log for log, _ in data["/apc/active"]], dtype=np.int64)
        act_val = np.array([bool(m.data) for _, m in data["/apc/active"]])
        if len(clock_log) > 1:
            stamps = clock_ns[_nearest(clock_log, act_log)]
        else:
            stamps = np.full(len(act_log), clock_ns[0] if len(clock_ns) else 0)
        table = dict(zip(stamps.tolist(), act_val.tolist(), strict=True))  # last per stamp
        keys = np.array(sorted(table), dtype=np.int64)
        run.t_active = keys / NS
        run.active = np.array([table[int(k)] for k in keys], dtype=bool)
    else:
        missing("/apc/active", "APC activity metrics are null")

    if "/apc/support_polygon" in data:
        poly = data["/apc/support_polygon"][-1][1]
        run.polygon = np.array([[p.x, p.y] for p in poly.polygon.points], dtype=float)
        if len(run.polygon) < 3:
            run.notes.append(f"/apc/support_polygon has {len(run.polygon)} vertices: ignored")
            run.polygon = None
    else:
        missing("/apc/support_polygon", "zmp_inside_fraction is null")

    if "/sim/foot_pose" in data:
        ns, msgs = _by_stamp(data["/sim/foot_pose"])
        quats = np.array([[m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                           m.pose.orientation.w] for m in msgs])  # fmt: skip
        run.t_tilt, run.tilt = ns / NS, _tilt(quats.reshape(-1, 4))
    else:
        missing("/sim/foot_pose", "foot tilt metrics are null")

    if "/sim/applied_wrench" in data:
        ns, msgs = _by_stamp(data["/sim/applied_wrench"])
        run.t_push = ns / NS
        run.push_force = np.array(
            [[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z] for m in msgs]
        ).reshape(-1, 3)
        run.push_link = [m.header.frame_id for m in msgs]
    else:
        missing("/sim/applied_wrench", "pushes is null")

    limits: dict[str, float] = {}
    if effort_limit is not None:
        run.effort_limits = np.full(len(joints), float(effort_limit))
        run.effort_limit_source = "--effort-limit"
    else:
        if "/robot_description" in data:
            limits = _effort_limits_from_urdf(data["/robot_description"][-1][1].data, joints)
        if len(limits) == len(joints):
            run.effort_limits = np.array([limits[j] for j in joints])
            run.effort_limit_source = "urdf"
        else:
            run.effort_limits = np.full(len(joints), DEFAULT_EFFORT_LIMIT)
            run.effort_limit_source = "default"
            run.notes.append(
                f"effort limits: {DEFAULT_EFFORT_LIMIT} N·m (no URDF limits in /robot_description)"
            )

    if "/diagnostics" in data:
        for _, msg in data["/diagnostics"]:
            for status in msg.status:
                values = {kv.key.strip().lower(): kv.value for kv in status.values}
                if "fallen" not in values:
                    continue
                fallen = _parse_bool(values["fallen"])
                if fallen is None:
                    continue
                run.diag_fallen = bool(run.diag_fallen) or fallen
                for key, value in values.items():
                    if key.startswith("fall_time") and value.strip():
                        try:
                            t_fall = float(value)
                        except ValueError:
                            continue
                        if run.diag_fall_time is None or t_fall < run.diag_fall_time:
                            run.diag_fall_time = t_fall
    if run.diag_fallen is None:
        run.notes.append("no /diagnostics with a 'fallen' value: fall from the foot tilt only")
    return run


def run_from_offline(
    log: Any,
    polygon: np.ndarray | None,
    effort_limits: np.ndarray,
    joints: Sequence[str],
    source: str,
    pushes: Sequence[Any] = (),
) -> RunData:
    """The series of an offline run (`apc_controller.loop.OfflineLog`), same shape as a bag's.

    The log keeps the push force of each step, not the link: the link comes from the scheduled
    ``pushes`` (`sim_bridge.push.Push`) active at that step, as the sim names it on
    ``/sim/applied_wrench`` (comma-separated if several).
    """
    t = np.asarray(log.t, dtype=float)
    dt = float(log.dt)
    k = np.rint(t / dt).astype(int)
    link = []
    for i, force in enumerate(log.push_force):
        if not np.linalg.norm(force) > 0:
            link.append("world")
            continue
        on = [
            p.link
            for p in pushes
            if round(p.start / dt) <= k[i] < round(p.start / dt) + round(p.duration / dt)
        ]
        link.append(",".join(on) if on else "unknown")
    return RunData(
        source=source,
        joints=tuple(joints),
        dt=dt,
        t=t,
        q=np.asarray(log.q),
        q_ref=np.asarray(log.q_ref),
        t_cmd=t,
        tau=np.asarray(log.tau),
        t_zmp=t,
        zmp=np.asarray(log.zmp_measured),
        t_zmp_model=t,
        zmp_model=np.asarray(log.zmp_model),
        t_active=t,
        active=np.asarray(log.active, dtype=bool),
        t_tilt=t,
        tilt=np.asarray(log.foot_tilt),
        polygon=None if polygon is None else np.asarray(polygon, dtype=float),
        t_push=t,
        push_force=np.asarray(log.push_force),
        push_link=link,
        effort_limits=np.asarray(effort_limits, dtype=float),
        effort_limit_source="config",
        diag_fallen=bool(np.any(log.fallen)),
        diag_fall_time=float(t[np.argmax(log.fallen)]) if np.any(log.fallen) else None,
        wall_span=None,
        notes=["offline run (no ROS): series from apc_controller.loop"],
    )


# --------------------------------------------------------------------------- metrics


def inside_polygon(points: np.ndarray, vertices: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """(K,) bool: each point of (K, 2) inside or on the convex polygon (V, 2), either winding."""
    v = np.asarray(vertices, dtype=float)
    a, b = v, np.roll(v, -1, axis=0)
    edge = b - a
    rel = points[:, None, :] - a[None, :, :]
    cross = edge[None, :, 0] * rel[:, :, 1] - edge[None, :, 1] * rel[:, :, 0]
    area = np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1])
    sign = 1.0 if area >= 0 else -1.0
    return np.all(sign * cross >= -tol, axis=1)


def runs_of(mask: np.ndarray) -> list[tuple[int, int]]:
    """[(first, last)] index pairs of the runs of True in a bool array."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return [(int(s), int(e) - 1) for s, e in zip(edges[::2], edges[1::2], strict=True)]


def push_windows(run: RunData) -> list[dict[str, Any]] | None:
    """The pushes of a run: maximal runs of consecutive steps with the same link and non-zero
    force. None when the run has no applied-wrench series."""
    if run.t_push is None or run.push_force is None or run.push_link is None:
        return None
    pushes: list[dict[str, Any]] = []
    active = np.linalg.norm(run.push_force, axis=1) > 1e-9
    start = None
    for i in range(len(run.t_push) + 1):
        same = (
            start is not None
            and i < len(run.t_push)
            and active[i]
            and run.push_link[i] == run.push_link[start]
            and np.allclose(run.push_force[i], run.push_force[start], atol=1e-9)
            and run.t_push[i] - run.t_push[i - 1] < 1.5 * run.dt
        )
        if same:
            continue
        if start is not None:
            last = i - 1
            pushes.append(
                {
                    "start_s": _round(run.t_push[start]),
                    "duration_s": _round(run.t_push[last] - run.t_push[start] + run.dt),
                    "link": run.push_link[start],
                    "force": [_round(f) for f in run.push_force[start]],
                }
            )
            start = None
        if i < len(run.t_push) and active[i]:
            start = i
    return pushes


def _round(x: float, digits: int = 9) -> float:
    return round(float(x), digits)


def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def compute_metrics(run: RunData, fall_tilt_deg: float = DEFAULT_FALL_TILT_DEG) -> dict[str, Any]:
    """Every metric of the run (see the module docstring); JSON-ready (no NaN)."""
    m: dict[str, Any] = {
        "source": run.source,
        "joints": list(run.joints),
        "dt_s": _round(run.dt),
        "duration_s": _round(run.t[-1] - run.t[0]) if len(run.t) else 0.0,
        "steps": len(run.t),
    }
    notes = list(run.notes)

    # tilt and fall
    tilt_fall_time = None
    if run.tilt is not None and len(run.tilt):
        m["max_foot_tilt_deg"] = _round(math.degrees(float(np.max(run.tilt))), 6)
        over = np.flatnonzero(run.tilt > math.radians(fall_tilt_deg))
        tilt_fall_time = float(run.t_tilt[over[0]]) if len(over) else None
    else:
        m["max_foot_tilt_deg"] = None
    fell_diag = bool(run.diag_fallen)
    m["fell"] = fell_diag or tilt_fall_time is not None
    if run.diag_fall_time is not None:
        m["fall_time_s"], m["fall_source"] = _round(run.diag_fall_time), "diagnostics"
    elif tilt_fall_time is not None:
        m["fall_time_s"], m["fall_source"] = _round(tilt_fall_time), "foot_tilt"
    else:
        m["fall_time_s"] = None
        m["fall_source"] = "diagnostics" if fell_diag else None
        if fell_diag:
            notes.append("/diagnostics report a fall without a fall time")
    m["fall_tilt_deg"] = fall_tilt_deg

    # tracking
    m.update(
        max_tracking_error_rad=None,
        max_tracking_error_joint=None,
        max_tracking_error_time_s=None,
        rms_tracking_error_rad=None,
        max_tracking_error_per_joint_rad=None,
    )
    if run.q_ref is not None:
        paired = ~np.isnan(run.q_ref).any(axis=1)
        if paired.any():
            err = np.abs(run.q[paired] - run.q_ref[paired])
            k, j = np.unravel_index(int(np.argmax(err)), err.shape)
            m["max_tracking_error_rad"] = _round(err[k, j])
            m["max_tracking_error_joint"] = run.joints[j]
            m["max_tracking_error_time_s"] = _round(run.t[paired][k])
            m["rms_tracking_error_rad"] = _round(math.sqrt(float(np.mean(err**2))))
            m["max_tracking_error_per_joint_rad"] = {
                name: _round(v) for name, v in zip(run.joints, err.max(axis=0), strict=True)
            }
            m["tracking_pairs"] = int(paired.sum())
        else:
            notes.append("no /apc/reference stamp matches a /joint_states stamp")

    # ZMP
    m["zmp_inside_fraction"] = None
    if run.zmp is not None and run.polygon is not None and len(run.zmp):
        finite = np.isfinite(run.zmp).all(axis=1)
        if finite.any():
            inside = inside_polygon(run.zmp[finite], run.polygon)
            m["zmp_inside_fraction"] = _round(float(np.mean(inside)))
        if not finite.all():
            notes.append(f"{int((~finite).sum())} ZMP samples undefined (no contact): not counted")
        m["support_polygon"] = [[_round(x), _round(y)] for x, y in run.polygon]

    # APC activity
    m["apc_active_fraction"] = None
    m["apc_activations"] = None
    if run.active is not None and len(run.active):
        m["apc_active_fraction"] = _round(float(np.mean(run.active)))
        m["apc_activations"] = [
            [_round(run.t_active[s]), _round(run.t_active[e] + run.dt)]
            for s, e in runs_of(run.active)
        ]

    # torques
    m["max_abs_torque_nm"] = None
    m["saturated_fraction"] = None
    if run.tau is not None and len(run.tau):
        finite = np.isfinite(run.tau)
        m["max_abs_torque_nm"] = _round(float(np.max(np.abs(run.tau[finite]))))
        limits = run.effort_limits if run.effort_limits is not None else DEFAULT_EFFORT_LIMIT
        at_limit = np.abs(run.tau) >= np.asarray(limits) - SATURATION_TOL
        m["saturated_fraction"] = _round(float(np.mean(at_limit.any(axis=1))))
        m["max_abs_torque_per_joint_nm"] = {
            name: _round(v) for name, v in zip(run.joints, np.abs(run.tau).max(axis=0), strict=True)
        }
    if run.effort_limits is not None:
        m["effort_limits_nm"] = [_round(x) for x in run.effort_limits]
        m["effort_limit_source"] = run.effort_limit_source

    m["pushes"] = push_windows(run)

    m["real_time_factor"] = None
    if run.wall_span and len(run.t) > 1:
        m["real_time_factor"] = _round((run.t[-1] - run.t[0]) / run.wall_span, 6)
    m["topics"] = dict(run.topics)
    m["notes"] = notes
    return m


# --------------------------------------------------------------------------- writing


def summary_text(metrics: Mapping[str, Any], out_dir: Path | None = None) -> str:
    """A few lines for stdout."""

    def num(x: Any, fmt: str) -> str:
        return "n/a" if x is None else format(x, fmt)

    m = metrics
    rtf = f", RTF {m['real_time_factor']:.2f}" if m.get("real_time_factor") else ""
    lines = [f"apc_report: {m['source']} ({m['duration_s']:.3f} s, {m['steps']} steps{rtf})"]
    if m["fell"]:
        when = f" at t = {m['fall_time_s']:.3f} s" if m.get("fall_time_s") is not None else ""
        lines.append(f"  FELL{when} ({m['fall_source']})")
    else:
        lines.append(f"  fell: no (max foot tilt {num(m['max_foot_tilt_deg'], '.2f')} deg)")
    if m["max_tracking_error_rad"] is not None:
        lines.append(
            f"  tracking error: max {m['max_tracking_error_rad']:.4f} rad "
            f"({m['max_tracking_error_joint']}, t = {m['max_tracking_error_time_s']:.3f} s), "
            f"rms {m['rms_tracking_error_rad']:.4f} rad"
        )
    inside = m["zmp_inside_fraction"]
    active = m["apc_active_fraction"]
    n_act = len(m["apc_activations"]) if m["apc_activations"] is not None else None
    lines.append(
        f"  ZMP inside polygon: {num(None if inside is None else 100 * inside, '.1f')} %, "
        f"APC active: {num(None if active is None else 100 * active, '.1f')} % of steps "
        f"({num(n_act, 'd')} activations)"
    )
    sat = m["saturated_fraction"]
    lines.append(
        f"  torque: max |tau| {num(m['max_abs_torque_nm'], '.3f')} N·m, saturated "
        f"{num(None if sat is None else 100 * sat, '.1f')} % of steps"
    )
    if m["pushes"] is not None:
        desc = "; ".join(
            f"{p['start_s']:.3f} s {p['link']} {p['force']} N {p['duration_s']:.3f} s"
            for p in m["pushes"]
        )
        lines.append(f"  pushes: {len(m['pushes'])}" + (f" ({desc})" if desc else ""))
    for note in m["notes"]:
        lines.append(f"  note: {note}")
    if out_dir is not None:
        lines.append(f"  wrote metrics.json and the figures in {out_dir}")
    return "\n".join(lines)


def _write_outputs(run: RunData, out_dir: Path, fall_tilt_deg: float, figures: bool,
                   echo: bool) -> dict[str, Any]:  # fmt: skip
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = compute_metrics(run, fall_tilt_deg)
    if figures:
        from apc_controller import figures as fig

        metrics["figures"] = fig.write_run_figures(run, metrics, out_dir)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    run.save(out_dir / RUN_FILE)
    if echo:
        print(summary_text(metrics, out_dir))
    return metrics


def default_output(bag: Path) -> Path:
    """The folder that holds the bag (``apc_bringup``'s layout: DIR/bag, DIR/metrics.json)."""
    return bag.resolve().parent


def write_report(
    bag: str | Path,
    out_dir: str | Path | None = None,
    *,
    effort_limit: float | None = None,
    fall_tilt_deg: float = DEFAULT_FALL_TILT_DEG,
    figures: bool = True,
    echo: bool = True,
) -> dict[str, Any]:
    """Report on a bag: ``metrics.json``, the four figures and ``run.npz`` in ``out_dir``.

    Returns:
        The metrics.

    Raises:
        ReportError: bad input (see `load_bag`).
    """
    bag = Path(bag)
    out = Path(out_dir) if out_dir is not None else default_output(bag)
    run = load_bag(bag, effort_limit)
    return _write_outputs(run, out, fall_tilt_deg, figures, echo)


def write_offline_report(
    scenario: str | Path, mode: str, duration: float, out_dir: str | Path, *, echo: bool = True
) -> dict[str, Any]:
    """Run a scenario offline (no ROS) and report on it like on a bag.

    Raises:
        ReportError: the scenario cannot be loaded or run.
    """
    from apc_controller.loop import run_scenario
    from apc_controller.scenario import load_scenario

    try:
        sc = load_scenario(scenario)
        log = run_scenario(sc, mode, duration)
    except ApcError as exc:
        raise ReportError(f"offline run of {scenario} failed: {exc}") from exc
    config = sc.controller
    limits = np.broadcast_to(np.asarray(config.effort_limits, dtype=float), (len(config.joints),))
    run = run_from_offline(
        log,
        config.polygon().vertices,
        limits,
        config.joints,
        f"offline {scenario} mode={mode}",
        sc.pushes,
    )
    return _write_outputs(run, Path(out_dir), DEFAULT_FALL_TILT_DEG, True, echo)


def load_run(path: str | Path) -> RunData:
    """A run for `compare_runs`: a report folder (``run.npz``), a folder holding ``bag/``, or a
    bag itself.

    Raises:
        ReportError: none of these.
    """
    path = Path(path)
    if path.is_dir() and (path / RUN_FILE).is_file():
        return RunData.load(path / RUN_FILE)
    if path.is_file() and path.suffix == ".npz":
        return RunData.load(path)
    if path.is_dir() and (path / "bag").is_dir():
        return load_bag(path / "bag")
    return load_bag(path)


_TABLE_ROWS = (
    ("fell", "fell"),
    ("fall_time_s", "fall time [s]"),
    ("max_foot_tilt_deg", "max foot tilt [deg]"),
    ("max_tracking_error_rad", "max tracking error [rad]"),
    ("max_tracking_error_joint", "  on joint"),
    ("max_tracking_error_time_s", "  at [s]"),
    ("rms_tracking_error_rad", "rms tracking error [rad]"),
    ("zmp_inside_fraction", "ZMP inside polygon"),
    ("apc_active_fraction", "APC active fraction"),
    ("apc_activations", "APC activations"),
    ("max_abs_torque_nm", "max abs torque [N·m]"),
    ("saturated_fraction", "saturated fraction"),
    ("pushes", "pushes"),
    ("duration_s", "duration [s]"),
    ("steps", "steps"),
    ("real_time_factor", "real-time factor"),
)


def _cell(key: str, value: Any) -> str:
    if value is None:
        return "n/a"
    if key in ("apc_activations", "pushes"):
        return str(len(value))
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def compare_runs(runs: Mapping[str, str | Path], out_dir: str | Path) -> dict[str, Any]:
    """Overlay figure (ZMP x/y, foot tilt, torques) and a side-by-side metrics table of runs.

    Args:
        runs: id -> report folder, run folder with ``bag/``, or bag; e.g. ``{"id": ..., "apc":
            ...}``.
        out_dir: gets ``compare_overlay.png``, ``compare_metrics.md`` and ``compare_metrics.json``.

    Returns:
        ``{"runs": {id: metrics}, "files": [...]}``.

    Raises:
        ReportError: a run cannot be read.
    """
    from apc_controller import figures as fig

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    loaded = {name: load_run(path) for name, path in runs.items()}
    metrics = {name: compute_metrics(run) for name, run in loaded.items()}
    fig.plot_comparison(loaded, metrics, out / "compare_overlay.png")
    names = list(loaded)
    lines = ["| metric | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for key, label in _TABLE_ROWS:
        lines.append(
            f"| {label} | " + " | ".join(_cell(key, metrics[n][key]) for n in names) + " |"
        )
    (out / "compare_metrics.md").write_text("\n".join(lines) + "\n")
    result = {
        "runs": metrics,
        "table": {key: {n: metrics[n][key] for n in names} for key, _ in _TABLE_ROWS},
        "files": ["compare_overlay.png", "compare_metrics.md", "compare_metrics.json"],
    }
    (out / "compare_metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


# --------------------------------------------------------------------------- CLI


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="apc_report",
        description="Metrics and the paper's figures (Fig. 8-11) from a recorded run.",
    )
    parser.add_argument("bag", type=Path, help="rosbag2 directory or MCAP file")
    parser.add_argument("-o", "--output", type=Path, help="output folder (default: the bag's)")
    parser.add_argument("--effort-limit", type=float, help="[N·m] (default: URDF, else 2)")
    parser.add_argument(
        "--fall-tilt-deg", type=float, default=DEFAULT_FALL_TILT_DEG, help="[deg], default 15"
    )
    parser.add_argument("--no-figures", action="store_true", help="metrics only")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``apc_report``: 0 on success, 2 on bad input (message, no traceback)."""
    args = _parser().parse_args(argv)
    if args.effort_limit is not None and not args.effort_limit > 0:
        print(f"apc_report: --effort-limit={args.effort_limit} must be > 0", file=sys.stderr)
        return 2
    if not 0 < args.fall_tilt_deg < 90:
        print(
            f"apc_report: --fall-tilt-deg={args.fall_tilt_deg} must be in (0, 90)", file=sys.stderr
        )
        return 2
    try:
        write_report(
            args.bag,
            args.output,
            effort_limit=args.effort_limit,
            fall_tilt_deg=args.fall_tilt_deg,
            figures=not args.no_figures,
        )
    except ReportError as exc:
        print(f"apc_report: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"apc_report: cannot write the report: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
