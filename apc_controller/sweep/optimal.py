"""The map's physical reference: the optimal push bound of every point (phase × direction), by
:mod:`apc_controller.optimal_bound`, one Dask task per point.

Each point is saved as it finishes (``OUTPUT/optimal/<phase>_<direction>.json``: the bound, the
continuation's attempts, the PyBullet replays of the largest feasible push and of the first
failed one), so that an interrupted run resumes where it stopped. The bound does not depend on
the controller: the pre-push state is the squat's under the scenario's controller (every
variant tracks it within 1e-3 rad).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from apc_controller.optimal_bound import (
    OcpSolution,
    OptimalBoundConfig,
    PushOcp,
    largest_feasible_push,
    prepush_state,
    replay,
    solvers,
)
from apc_controller.sweep.engine import Engine, EngineConfig
from apc_controller.sweep.progress import log
from apc_controller.sweep.settings import SweepSettings, direction_key, load_base, sweep_sim_config
from apc_controller.sweep.store import provenance
from apc_controller.sweep.trial import TrialSetup, force_vector
from msg_tools.errors import ApcError

__all__ = ["attach_optimal", "optimal_point", "point_setups", "run_optimal"]

SCHEMA = "apc_sweep.optimal/1"


def point_setups(settings: SweepSettings) -> list[tuple[str, float, TrialSetup]]:
    """(phase, direction [deg], setup) of every point; the setup's controller is the
    scenario's (its pre-push state is the squat's)."""
    scenario = load_base(settings.scenario)
    sim = sweep_sim_config(scenario.sim, settings)
    return [
        (phase, angle, TrialSetup(sim, scenario.controller, t, settings.survival,
                                  settings.push_link, settings.push_offset,
                                  settings.push_duration))
        for phase, t in settings.phases.items()
        for angle in settings.directions
    ]  # fmt: skip


def _replay_summary(setup: TrialSetup, ocp: PushOcp, solution: OcpSolution) -> dict[str, Any]:
    """``solution`` played in PyBullet from a fresh pre-push state: largest tilt [deg], a fall,
    the joints' largest distance to the reference at the horizon's end [rad]."""
    sim, prepush = prepush_state(setup.sim, setup.controller, setup.push_time)
    try:
        seen, _ = replay(sim, prepush, ocp, solution, setup.push_link, setup.push_offset,
                         setup.push_duration)  # fmt: skip
    finally:
        sim.close()
    q_ref, _, _ = prepush.trajectory.sample(seen[-1].time)
    return {
        "max_tilt_deg": math.degrees(max(o.foot_tilt for o in seen)),
        "fallen": any(bool(o.fallen) for o in seen),
        "end_joint_error": float(np.abs(seen[-1].q - q_ref).max()),
    }


def optimal_point(setup: TrialSetup, angle: float, config: OptimalBoundConfig) -> dict[str, Any]:
    """The optimal bound of one point (on a worker): the continuation and both replays."""
    t0 = time.perf_counter()
    sim, prepush = prepush_state(setup.sim, setup.controller, setup.push_time)
    sim.close()
    ocp = PushOcp(prepush, setup.controller, config, setup.push_link, setup.push_offset,
                  setup.push_duration)  # fmt: skip
    result = largest_feasible_push(lambda f, warm: ocp.solve(force_vector(angle, f), warm), config)
    rec: dict[str, Any] = {
        "direction_deg": angle,
        "push_time": setup.push_time,
        "force": result.largest,
        "first_failed": result.first_failed,
        "attempts": [list(a) for a in result.attempts],
        "replay_largest": None if result.best is None else _replay_summary(setup, ocp, result.best),
        "replay_first_failed": None if result.failed is None
        else _replay_summary(setup, ocp, result.failed),
    }
    rec["wall_time_s"] = time.perf_counter() - t0
    return rec


def _path(out: Path, phase: str, angle: float) -> Path:
    return out / "optimal" / f"{phase}_{direction_key(angle)}.json"


def _identity(setup: TrialSetup) -> str:
    """What a saved point was computed from (robot, squat, push): a digest of the setup."""
    return hashlib.sha256(repr(setup).encode()).hexdigest()[:16]


def _read_done(
    out: Path, phase: str, angle: float, setup: TrialSetup, config: OptimalBoundConfig
) -> dict | None:
    """A point saved by an earlier run of the same setup and settings, else None."""
    path = _path(out, phase, angle)
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if (doc.get("schema") != SCHEMA or doc.get("config") != asdict(config)
            or doc.get("setup") != _identity(setup)):  # fmt: skip
        return None
    return doc["result"]


def run_optimal(
    settings: SweepSettings, engine: EngineConfig, out: Path,
    config: OptimalBoundConfig | None = None, compute: bool = True,
) -> dict[str, dict[str, dict[str, Any]]]:
    """The optimal bound of every point of ``settings``: points saved in ``out/optimal`` are
    read back, the others run on the engine (one task each) and saved as they finish.

    Args:
        compute: False: only the points saved earlier (the others are left out, nothing runs).

    Returns:
        phase -> direction key -> the point's record (:func:`optimal_point`).

    Raises:
        MissingDependencyError: crocoddyl or mim-solvers is not installed here.
        ApcError: a point failed on the cluster.
    """
    from distributed import as_completed

    config = OptimalBoundConfig() if config is None else config
    if compute:
        solvers()  # here first: a missing crocoddyl is one line, not a failed task per point
    table: dict[str, dict[str, dict[str, Any]]] = {ph: {} for ph in settings.phases}
    todo = []
    for phase, angle, setup in point_setups(settings):
        done = _read_done(out, phase, angle, setup, config)
        if done is None:
            todo.append((phase, angle, setup))
        else:
            table[phase][direction_key(angle)] = done
    total = len(settings.phases) * len(settings.directions)
    if not compute:
        log(f"optimal bound: {total - len(todo)} of {total} points saved earlier; "
            f"{len(todo)} not computed")  # fmt: skip
        return table
    log(f"optimal bound: {len(todo)} of {total} points to compute"
        + (f" ({total - len(todo)} saved earlier)" if len(todo) < total else ""))
    if not todo:
        return table
    (out / "optimal").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    source = provenance()
    with Engine(engine) as cluster:
        submitted = cluster.map_calls(optimal_point, [setup for _, _, setup in todo],
                                      [angle for _, angle, _ in todo], [config] * len(todo))
        futures = dict(zip(submitted, todo, strict=True))
        completed = as_completed(list(futures), loop=cluster.client.loop)
        for n, future in enumerate(completed, start=1):
            phase, angle, setup = futures[future]
            try:
                rec = cluster.result(future)
            except Exception as exc:
                raise ApcError(f"optimal bound of {phase}/{angle:g}° failed: "
                               f"{type(exc).__name__}: {exc}") from exc  # fmt: skip
            path = _path(out, phase, angle)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps({"schema": SCHEMA, "config": asdict(config),
                                       "phase": phase, "setup": _identity(setup),
                                       "source": source, "result": rec},
                                      indent=1) + "\n")
            os.replace(tmp, path)
            table[phase][direction_key(angle)] = rec
            log(f"optimal bound {n}/{len(todo)}: {phase}/{angle:g}° {rec['force']:.2f} N "
                f"({rec['wall_time_s']:.0f} s; {time.perf_counter() - t0:.0f} s so far)")
    return table


def attach_optimal(doc: dict[str, Any], table: Mapping[str, Mapping[str, Any]],
                   config: OptimalBoundConfig) -> None:
    """Put the optimal table in a sweep.json document and every result's fraction of it."""
    doc["optimal"] = {"config": asdict(config), "points": table}
    for controller in doc.get("results", {}).values():
        for phase, by_key in controller.items():
            for key, rec in by_key.items():
                bound = table.get(phase, {}).get(key)
                force = None if bound is None else bound["force"]
                rec["bound_optimal"] = force
                rec["fraction_optimal"] = rec["force"] / force if force else None
