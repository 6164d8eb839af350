"""Every metric of a run, from its series (`RunData`); JSON-ready (no NaN).

Metrics (``null`` with a note in ``notes`` when the topic they need is missing):

- ``complete``: the recording holds every step of the run on every per-step topic (see
  `apc_controller.report.coverage`); ``coverage`` says per topic what it holds and lists the
  holes. When it is false, the metrics are those of the window every topic covers.
- ``duration_s``: last minus first ``/joint_states`` stamp; ``steps``: distinct stamps.
- ``fell``: the sim published a ``/sim/fall`` or the foot tilt (from ``/sim/foot_pose``)
  exceeds ``--fall-tilt-deg`` (15°); ``fall_time_s``: the stamp of the sim's first ``/sim/fall``
  if there is one, else the first stamp above the tilt threshold (``fall_source``: ``sim`` or
  ``foot_tilt``).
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

import math
from typing import Any

import numpy as np

from apc_controller.report.series import DEFAULT_EFFORT_LIMIT, RunData

DEFAULT_FALL_TILT_DEG = 15.0
SATURATION_TOL = 1e-6  # [N·m]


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
        # None: not checked (a run file written before coverage existed)
        "complete": None if run.coverage is None else bool(run.coverage["complete"]),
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
    m["fell"] = bool(run.sim_fallen) or tilt_fall_time is not None
    if run.sim_fall_time is not None:
        m["fall_time_s"], m["fall_source"] = _round(run.sim_fall_time), "sim"
    elif tilt_fall_time is not None:
        m["fall_time_s"], m["fall_source"] = _round(tilt_fall_time), "foot_tilt"
    else:
        m["fall_time_s"], m["fall_source"] = None, None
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
        step = run.dt * run.every_steps("/apc/active")  # the span of each value [s]
        m["apc_activations"] = [
            [_round(run.t_active[s]), _round(run.t_active[e] + step)]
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
    m["coverage"] = run.coverage
    return m




#: The metrics a person compares first: (key, label), for the tables of the page and the
#: markdown comparison.
TABLE_ROWS = (
    ("complete", "recording complete"),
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


def cell(key: str, value: Any) -> str:
    """A metric as table text: counts for lists, yes/no, 4 significant digits."""
    if value is None:
        return "n/a"
    if key in ("apc_activations", "pushes"):
        return str(len(value))
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)
