"""The series of one run on sim time (`RunData`), from a bag or from an offline run.

Everything the report computes or draws reads these arrays; `save`/`load` keep them in
``run.npz`` beside the report so that `compare_runs` need not read the bags again.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from msg_tools.errors import ApcError

NS = 1_000_000_000
RUN_FILE = "run.npz"  # the series of a report, for compare_runs
DEFAULT_EFFORT_LIMIT = 2.0  # [N·m], the paper's servo limit


class ReportError(ApcError):
    """The input cannot be reported on (not a bag, no /joint_states ...); says why."""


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
        t_active, active: (A,), (A,) bool, projection active per step (or per explained
            step: the controller's explain_period, `every_steps`).
        t_tilt, tilt: (P,) foot tilt [rad].
        polygon: (V, 2) support polygon vertices [m] (sole frame) or None.
        t_push, push_force, push_link: per state, the push applied from it on (the sim's
            ``/sim/applied_wrench``, published on change, held): stamp [s], force (3,) [N]
            world, link ('' or 'world' = none).
        effort_limits: (n,) [N·m]; effort_limit_source: where they came from.
        sim_fallen: the sim's ``/sim/fall`` (True: a message, False: the topic without one),
            None if the source has no such topic.
        sim_fall_time: [s] the first fall's sim time, or None.
        wall_span: log-time span of the states [s] or None.
        topics: message count per topic in the source.
        notes: what was missing or odd.
        coverage: what the source holds per topic (`apc_controller.report.coverage`), None if
            it was not checked (a run file of an older version).
        push_requests: the push requests seen on ``/sim/push`` (decoded JSON), in order.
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
    sim_fallen: bool | None = None
    sim_fall_time: float | None = None
    wall_span: float | None = None
    topics: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    coverage: dict[str, Any] | None = None
    push_requests: list[Any] = field(default_factory=list)

    _ARRAYS = ("t", "q", "q_ref", "t_cmd", "tau", "t_zmp", "zmp", "t_zmp_model", "zmp_model",
               "t_active", "active", "t_tilt", "tilt", "polygon", "t_push", "push_force",
               "effort_limits")  # fmt: skip
    _META = ("source", "dt", "push_link", "effort_limit_source", "sim_fallen", "sim_fall_time",
             "wall_span", "topics", "notes", "coverage", "push_requests")  # fmt: skip

    def every_steps(self, topic: str) -> int:
        """Steps per message of ``topic`` by the coverage (an explanation topic of the
        controller, once per ``explain_period``), 1 for every step or when unknown."""
        topics = (self.coverage or {}).get("topics") or {}
        return int((topics.get(topic) or {}).get("every_steps", 1))

    def save(self, path: Path) -> None:
        """Write the series to an ``.npz`` (what `compare_runs` reads back)."""
        arrays = {k: getattr(self, k) for k in self._ARRAYS if getattr(self, k) is not None}
        meta = {k: getattr(self, k) for k in self._META}
        meta["joints"] = list(self.joints)
        np.savez_compressed(path, meta=np.array(json.dumps(meta)), **arrays)

    @classmethod
    def load(cls, path: Path) -> RunData:
        """Read what `save` wrote (also the files of versions without coverage).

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
        sim_fallen=bool(np.any(log.fallen)),
        sim_fall_time=float(t[np.argmax(log.fallen)]) if np.any(log.fallen) else None,
        wall_span=None,
        notes=["offline run (no ROS): series from apc_controller.loop"],
        push_requests=[
            {"link": p.link, "force": list(p.force), "offset": list(p.offset), "start": p.start,
             "duration": p.duration}
            for p in pushes
        ],
    )
