"""A bag -> the series of its run (`RunData`) and its coverage, no rclpy.

The bag is read with `msg_tools.bag.BagReader` (ours, ``ros2 bag record -s mcap``'s, a killed
recorder's, or rosbags' writer's). The per-step (1 kHz) types decode with the CDR decoders of
`msg_tools.conversions` (rosbags' generic decoder costs ~40 µs a message); anything else, or a
message they refuse (big-endian CDR), goes through rosbags.

Time base: the header stamps (sim time) everywhere, never the log (receive) times, except for
``/apc/active`` (std_msgs/Bool, no stamp): each one takes the stamp of the controller message
received closest to it (``/joint_commands``, else ``/apc/zmp``...), which the controller publishes
in the same step. ``/apc/reference`` and ``/joint_commands`` pair with ``/joint_states`` by
stamp. Before any series is built, `check_coverage` finds what each per-step topic holds; when
the topics do not all cover the same steps, every series is cut to the window they all cover.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from apc_controller.report.coverage import (
    ON_CHANGE_TOPICS,
    STEP_TOPICS,
    Coverage,
    check_coverage,
)
from apc_controller.report.series import (
    DEFAULT_EFFORT_LIMIT,
    NS,
    ReportError,
    RunData,
)
from msg_tools import cdr
from msg_tools import conversions as cv
from msg_tools.geometry import sole_tilt
from msg_tools.paths import ROBOT_JOINTS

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
    "/sim/fall",
    "/sim/push",
    # read for their coverage only
    "/clock",
    "/foot/wrench",
    "/foot/ankle_wrench",
)
# Controller topics published in the same step as /apc/active, in order of preference.
_ACTIVE_CLOCKS = ("/joint_commands", "/apc/zmp", "/apc/zmp_model", "/apc/reference")


# ---- records of the per-step types: the tuples of the msg_tools.conversions decoders


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * NS + int(stamp.nanosec)


def _joint_state(m: Any) -> tuple:
    return (_ns(m.header.stamp), tuple(m.name), np.asarray(m.position, dtype=float),
            np.asarray(m.velocity, dtype=float), np.asarray(m.effort, dtype=float))  # fmt: skip


def _point(m: Any) -> tuple:
    p = m.point
    return _ns(m.header.stamp), m.header.frame_id, np.array([p.x, p.y, p.z])


def _pose(m: Any) -> tuple:
    p, o = m.pose.position, m.pose.orientation
    return (_ns(m.header.stamp), m.header.frame_id, np.array([p.x, p.y, p.z]),
            np.array([o.x, o.y, o.z, o.w]))  # fmt: skip


def _wrench(m: Any) -> tuple:
    f, t = m.wrench.force, m.wrench.torque
    return _ns(m.header.stamp), m.header.frame_id, np.array([f.x, f.y, f.z, t.x, t.y, t.z])


#: msgtype -> (decoder of CDR bytes, the same record from a rosbags message)
_RECORDS: dict[str, tuple[Callable[[bytes], Any], Callable[[Any], Any]]] = {
    "sensor_msgs/msg/JointState": (cdr.joint_state_from_cdr, _joint_state),
    "geometry_msgs/msg/PointStamped": (cdr.point_stamped_from_cdr, _point),
    "geometry_msgs/msg/PoseStamped": (cdr.pose_stamped_from_cdr, _pose),
    "geometry_msgs/msg/WrenchStamped": (cdr.wrench_stamped_from_cdr, _wrench),
    "rosgraph_msgs/msg/Clock": (cdr.clock_from_cdr, lambda m: _ns(m.clock)),
    "std_msgs/msg/Bool": (cdr.bool_from_cdr, lambda m: bool(m.data)),
}
#: per-step topics whose stamps are all the report needs of them
_STAMP_ONLY = ("/clock", "/foot/wrench", "/foot/ankle_wrench")


def _read_topics(bag: Any, topics: Sequence[str]) -> dict[str, list[tuple[int, Any]]]:
    """``{topic: [(log time [ns], record or message)]}``: the per-step types as the tuples of
    the msg_tools decoders (a stamp [ns] only for `_STAMP_ONLY`), anything else as rosbags
    messages."""
    out: dict[str, list[tuple[int, Any]]] = {t: [] for t in topics}
    for raw in bag.messages(topics):
        pair = _RECORDS.get(raw.msgtype)
        rec = None
        if pair is not None:
            try:
                if raw.topic in _STAMP_ONLY and raw.msgtype != "rosgraph_msgs/msg/Clock":
                    rec = cdr.stamp_from_cdr(raw.data)
                else:
                    rec = pair[0](raw.data)
            except cv.ConversionError:
                rec = None
            if rec is None:
                rec = pair[1](bag.deserialize(raw))
                if raw.topic in _STAMP_ONLY and not isinstance(rec, int):
                    rec = rec[0]
        else:
            rec = bag.deserialize(raw)
        out[raw.topic].append((raw.log_time_ns, rec))
    return out


def _by_stamp(items: list[tuple[int, Any]]) -> tuple[np.ndarray, list[Any]]:
    """Records keyed by stamp: (stamps [ns] sorted, records), the last one per stamp."""
    table: dict[int, Any] = {}
    for _, rec in items:
        table[rec[0]] = rec
    keys = sorted(table)
    return np.array(keys, dtype=np.int64), [table[k] for k in keys]


def _reorder(names: Sequence[str], joints: Sequence[str]) -> list[int] | None:
    lookup = {n: i for i, n in enumerate(names)}
    if any(j not in lookup for j in joints):
        return None
    return [lookup[j] for j in joints]


_POSITION, _EFFORT = 2, 4  # fields of a JointState record (stamp, names, position, v, effort)


def _joint_rows(
    recs: list[Any], joints: Sequence[str], index: int
) -> tuple[np.ndarray, np.ndarray]:
    """(ok mask, values (len(recs), n)) of one JointState array field, reordered by name."""
    out = np.full((len(recs), len(joints)), np.nan)
    ok = np.zeros(len(recs), dtype=bool)
    cache: dict[tuple[str, ...], list[int] | None] = {}
    for i, rec in enumerate(recs):
        names = rec[1]
        if names not in cache:
            cache[names] = _reorder(names, joints)
        order = cache[names]
        values = rec[index]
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


def _nearest(sorted_keys: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Index of the nearest element of ``sorted_keys`` for each of ``values``."""
    idx = np.clip(np.searchsorted(sorted_keys, values), 1, len(sorted_keys) - 1)
    left, right = sorted_keys[idx - 1], sorted_keys[idx]
    return np.where(values - left <= right - values, idx - 1, idx)


def _stamp_active(data: dict[str, list[tuple[int, Any]]]) -> np.ndarray:
    """Give each /apc/active value the stamp of the controller message received closest to it:
    the records become ``(stamp [ns], value)``.

    Returns:
        The stamps [ns] by which /apc/active counts for its coverage: paired by order with a
        controller topic that holds as many messages (the controller publishes them in the
        same step, so the i-th of each answer the same state), else the stamps above. The
        closest receipt misplaces a few per cent of the values on a busy machine (two topics'
        messages interleave); the metrics keep it so as not to change.
    """
    clock_topic = next((c for c in _ACTIVE_CLOCKS if data.get(c)), "/joint_states")
    clock_log = np.array([log for log, _ in data[clock_topic]], dtype=np.int64)
    clock_ns = np.array([rec[0] for _, rec in data[clock_topic]], dtype=np.int64)
    order = np.argsort(clock_log, kind="stable")
    clock_log, clock_ns = clock_log[order], clock_ns[order]
    act_log = np.array([log for log, _ in data["/apc/active"]], dtype=np.int64)
    if len(clock_log) > 1:
        stamps = clock_ns[_nearest(clock_log, act_log)]
    else:
        stamps = np.full(len(act_log), clock_ns[0] if len(clock_ns) else 0)
    data["/apc/active"] = [(log, (int(s), value)) for (log, value), s in
                           zip(data["/apc/active"], stamps, strict=True)]  # fmt: skip
    same_count = next((c for c in _ACTIVE_CLOCKS if len(data.get(c, ())) == len(act_log)), None)
    if same_count is None:
        return stamps
    return np.array([rec[0] for _, rec in data[same_count]], dtype=np.int64)


def _stamp_of(rec: Any) -> int:
    return rec if isinstance(rec, int) else rec[0]


def _coverage(data: dict[str, list[tuple[int, Any]]], counts: dict[str, int], dt: float,
              active_stamps: np.ndarray | None) -> Coverage:  # fmt: skip
    stamps = {
        t: np.array([_stamp_of(rec) for _, rec in data[t]], dtype=np.int64)
        for t in STEP_TOPICS
        if t in data
    }
    if active_stamps is not None:
        stamps["/apc/active"] = active_stamps
    return check_coverage(stamps, counts, dt, declared=counts)


def _cut(data: dict[str, list[tuple[int, Any]]], lo_ns: int, hi_ns: int) -> None:
    """Keep the messages of the per-step topics stamped in [lo_ns, hi_ns] (of a topic published
    on change, also the last one before: its value holds at lo_ns)."""
    for topic in STEP_TOPICS:
        if topic in data:
            items = data[topic]
            start = lo_ns
            if topic in ON_CHANGE_TOPICS:
                start = max((_stamp_of(r) for _, r in items if _stamp_of(r) <= lo_ns),
                            default=lo_ns)  # fmt: skip
            data[topic] = [(log, r) for log, r in items if start <= _stamp_of(r) <= hi_ns]


def load_bag(path: str | Path, effort_limit: float | None = None) -> RunData:
    """Read the series of a run from a bag, with its coverage (`RunData.coverage`).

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

    # the step, then what every per-step topic holds, then the window they all cover
    js_stamps = np.unique([rec[0] for _, rec in data["/joint_states"]])
    dt = float(np.median(np.diff(js_stamps / NS))) if len(js_stamps) > 1 else 0.001
    active_stamps = _stamp_active(data) if "/apc/active" in data else None
    declared = {t: n for t, n in topics.items() if t in STEP_TOPICS}
    coverage = _coverage(data, declared, dt, active_stamps)
    if coverage.window is not None and not coverage.window_is_span():
        lo, hi = coverage.window
        _cut(data, round((lo - 0.5) * dt * NS), round((hi + 0.5) * dt * NS))  # half a step
        notes.append(
            f"the per-step topics do not all cover steps {coverage.first}..{coverage.last}: "
            f"every series is cut to steps {lo}..{hi}, the window they all cover"
        )
    if not data["/joint_states"]:
        raise ReportError(f"{path}: no /joint_states message in the window every topic covers")

    run = _states(path, data, topics, notes)
    run.coverage = coverage.to_dict()
    _answers(run, data)
    _sim_series(run, data)
    _effort_limits(run, data, effort_limit)
    _sim_fall(run, data, topics)
    for _, msg in data.get("/sim/push", ()):
        try:
            run.push_requests.append(json.loads(msg.data))
        except (ValueError, AttributeError):
            run.push_requests.append({"text": str(getattr(msg, "data", msg))})
    return run


def _states(path: Path, data: dict[str, list[tuple[int, Any]]], topics: dict[str, int],
            notes: list[str]) -> RunData:  # fmt: skip
    """The time base: the joint positions of /joint_states by stamp."""
    js_log = np.array([log for log, _ in data["/joint_states"]], dtype=np.int64)
    js_ns, js_recs = _by_stamp(data["/joint_states"])
    names = js_recs[0][1]
    joints = ROBOT_JOINTS if set(names) == set(ROBOT_JOINTS) else names
    ok, q = _joint_rows(js_recs, joints, _POSITION)
    if not ok.any():
        raise ReportError(f"{path}: no /joint_states message has positions for {list(joints)}")
    if not ok.all():
        notes.append(f"{int((~ok).sum())} /joint_states messages with other joints left out")
    js_ns, q = js_ns[ok], q[ok]
    t = js_ns / NS
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.001
    # Wall span: from the last receipt of the first state (the sim re-sends state 0 until the
    # controller answers) to the first receipt of the last one.
    js_all = np.array([rec[0] for _, rec in data["/joint_states"]], dtype=np.int64)
    wall_span = None
    if len(js_ns) > 1:
        first = js_log[js_all == js_ns[0]].max()
        last = js_log[js_all == js_ns[-1]].min()
        wall_span = float(last - first) / NS if last > first else None
    run = RunData(str(path), tuple(joints), dt, t, q, topics=topics, notes=notes)
    run.wall_span = wall_span
    return run


def _missing(run: RunData, topic: str, what: str) -> None:
    run.notes.append(f"no {topic} messages: {what}")


def _answers(run: RunData, data: dict[str, list[tuple[int, Any]]]) -> None:
    """The controller's series: reference (paired by stamp), torques, ZMPs, activity."""
    js_ns = np.rint(run.t * NS).astype(np.int64)
    if data.get("/apc/reference"):
        ref_ns, ref_recs = _by_stamp(data["/apc/reference"])
        ok_ref, ref = _joint_rows(ref_recs, run.joints, _POSITION)
        row = {int(ns): i for i, ns in enumerate(ref_ns) if ok_ref[i]}
        q_ref = np.full_like(run.q, np.nan)
        for i, ns in enumerate(js_ns):
            j = row.get(int(ns))
            if j is not None:
                q_ref[i] = ref[j]
        run.q_ref = q_ref
        unpaired = int(np.isnan(q_ref[:, 0]).sum())
        every = run.every_steps("/apc/reference")
        if every > 1:
            run.notes.append(f"/apc/reference once per {every} steps (the controller's "
                             f"explain_period): tracking error on the {len(js_ns) - unpaired} "
                             "states it explains")
        elif unpaired:
            run.notes.append(f"{unpaired} states have no /apc/reference with their stamp")
    else:
        _missing(run, "/apc/reference", "tracking error metrics are null")

    if data.get("/joint_commands"):
        cmd_ns, cmd_recs = _by_stamp(data["/joint_commands"])
        ok_cmd, tau = _joint_rows(cmd_recs, run.joints, _EFFORT)
        run.t_cmd, run.tau = cmd_ns[ok_cmd] / NS, tau[ok_cmd]
    else:
        _missing(run, "/joint_commands", "torque metrics are null")

    for topic, attr in (("/apc/zmp", "zmp"), ("/apc/zmp_model", "zmp_model")):
        if data.get(topic):
            ns, recs = _by_stamp(data[topic])
            setattr(run, "t_" + attr, ns / NS)
            setattr(run, attr, np.array([rec[2][:2] for rec in recs]).reshape(-1, 2))
        elif topic == "/apc/zmp":
            _missing(run, topic, "zmp_inside_fraction is null")

    if data.get("/apc/active"):
        table = dict(rec for _, rec in data["/apc/active"])  # the last value per stamp
        keys = np.array(sorted(table), dtype=np.int64)
        run.t_active = keys / NS
        run.active = np.array([table[int(k)] for k in keys], dtype=bool)
    else:
        _missing(run, "/apc/active", "APC activity metrics are null")

    if "/apc/support_polygon" in data:
        poly = data["/apc/support_polygon"][-1][1]
        run.polygon = np.array([[p.x, p.y] for p in poly.polygon.points], dtype=float)
        if len(run.polygon) < 3:
            run.notes.append(f"/apc/support_polygon has {len(run.polygon)} vertices: ignored")
            run.polygon = None
    else:
        _missing(run, "/apc/support_polygon", "zmp_inside_fraction is null")


def _sim_series(run: RunData, data: dict[str, list[tuple[int, Any]]]) -> None:
    """The sim's series besides the states: foot tilt, applied wrench."""
    if data.get("/sim/foot_pose"):
        ns, recs = _by_stamp(data["/sim/foot_pose"])
        quats = np.array([rec[3] for rec in recs])
        run.t_tilt, run.tilt = ns / NS, sole_tilt(quats.reshape(-1, 4))
    else:
        _missing(run, "/sim/foot_pose", "foot tilt metrics are null")

    if data.get("/sim/applied_wrench"):
        # Published on change: each state gets the last message stamped at or before it (a
        # bag of one message per step gives the same); the states before the first are unknown.
        ns, recs = _by_stamp(data["/sim/applied_wrench"])
        idx = np.searchsorted(ns, np.rint(run.t * NS).astype(np.int64), side="right") - 1
        known = idx >= 0
        idx = idx[known]
        forces = np.array([rec[2][:3] for rec in recs], dtype=float).reshape(-1, 3)
        run.t_push = run.t[known]
        run.push_force = forces[idx]
        run.push_link = [recs[i][1] for i in idx]
    else:
        _missing(run, "/sim/applied_wrench", "pushes is null")


def _effort_limits(run: RunData, data: dict[str, list[tuple[int, Any]]],
                   effort_limit: float | None) -> None:  # fmt: skip
    n = len(run.joints)
    if effort_limit is not None:
        run.effort_limits = np.full(n, float(effort_limit))
        run.effort_limit_source = "--effort-limit"
        return
    limits: dict[str, float] = {}
    if "/robot_description" in data:
        limits = _effort_limits_from_urdf(data["/robot_description"][-1][1].data, run.joints)
    if len(limits) == n:
        run.effort_limits = np.array([limits[j] for j in run.joints])
        run.effort_limit_source = "urdf"
    else:
        run.effort_limits = np.full(n, DEFAULT_EFFORT_LIMIT)
        run.effort_limit_source = "default"
        run.notes.append(
            f"effort limits: {DEFAULT_EFFORT_LIMIT} N·m (no URDF limits in /robot_description)"
        )


def _sim_fall(run: RunData, data: dict[str, list[tuple[int, Any]]],
              topics: Mapping[str, int]) -> None:
    """The sim's word on a fall: its ``/sim/fall`` messages (one per fall, stamped with the
    fall's sim time; the first counts). A bag that has the topic but no message on it: no
    fall; one without the topic: the sim's word is unknown."""
    falls = [_ns(msg.stamp) for _, msg in data.get("/sim/fall", ())]
    if falls:
        run.sim_fallen, run.sim_fall_time = True, min(falls) / NS
    elif "/sim/fall" in topics:
        run.sim_fallen = False
    else:
        run.notes.append("no /sim/fall topic in the bag: fall from the foot tilt only")
