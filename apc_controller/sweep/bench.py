"""How fast the sweep runs: trials per second with 1 and 2 local workers, and what the engine
costs per trial against two floors measured in the same run.

The map is small and fixed (``orthogonal``, phase ``start``, 8 directions, 0.5 N; about 65
trials), so that the numbers compare between runs and machines. Each engine run starts its
local cluster (its start-up and close times are reported apart and counted in the wall time,
since a user waits for them too). The floors:

* ``direct``: the same searches one after the other in this process, one
  :class:`~apc_controller.sweep.trial.PushTrialRunner` per phase, no engine;
* ``pool_<n>``: a plain process pool (:class:`concurrent.futures.ProcessPoolExecutor`, ``n``
  spawned processes that import the trial modules first, as the cluster's workers do), one task
  per point running the point's whole search in its worker, the design of the sweep's pool
  before Dask (one result per point: nothing kept of a point's trials until it ends, no
  resume, no retry). It lives here only, as the yardstick of the engine.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from typing import Any

from apc_controller.sweep.bounds import capture_point_table
from apc_controller.sweep.engine import EngineConfig, import_trials, runner_for
from apc_controller.sweep.progress import Progress
from apc_controller.sweep.run import run_sweep
from apc_controller.sweep.search import find_max_force
from apc_controller.sweep.settings import (
    SweepSettings,
    default_phases,
    direction_angles,
    direction_key,
    load_base,
    sweep_sim_config,
)
from apc_controller.sweep.trial import PushTrialRunner, TrialSetup, force_vector
from apc_controller.sweep.variants import variant_table
from msg_tools.paths import share_file

__all__ = ["bench_settings", "format_bench", "measure"]


def bench_settings(quick: bool = False) -> SweepSettings:
    """The benchmark's map (``quick``: 4 directions instead of 8)."""
    scenario = str(share_file("config/paper_squat.yaml"))
    base = load_base(scenario)
    phases = default_phases(base.controller, base.sim.time_step)
    return SweepSettings(
        scenario=scenario,
        controllers=("orthogonal",),
        phases={"start": phases["start"]},
        directions=direction_angles(4 if quick else 8),
        resolution=0.5,
    )


def _points(settings: SweepSettings) -> list[tuple[TrialSetup, float, float]]:
    """(setup, direction [deg], LIP bound [N]) of every point of the map, in the sweep's order."""
    scenario = load_base(settings.scenario)
    sim = sweep_sim_config(scenario.sim, settings)
    survival = replace(settings.survival, sim_fall_tilt_deg=sim.fall_tilt_deg)
    bounds = capture_point_table(scenario.controller, settings)
    table = variant_table()
    return [
        (TrialSetup(sim, table[name].apply(scenario.controller), t, survival,
                    settings.push_link, settings.push_offset, settings.push_duration),
         angle, bounds[phase]["directions"][direction_key(angle)]["force"])
        for name in settings.controllers
        for phase, t in settings.phases.items()
        for angle in settings.directions
    ]  # fmt: skip


def _search(
    runner: PushTrialRunner, angle: float, bound: float, resolution: float, bracket: float,
    max_force: float,
) -> int:  # fmt: skip
    """One point's whole search with ``runner``; returns the trials it ran."""

    def trial(force: float) -> Any:
        return runner.trial(force_vector(angle, force))[0]

    return len(find_max_force(trial, bound, resolution, bracket, max_force).trials)


def _direct(settings: SweepSettings) -> tuple[int, float]:
    """(trials, wall time [s]) of the map run point by point in this process."""
    t0 = time.perf_counter()
    runners: dict[TrialSetup, PushTrialRunner] = {}
    trials = 0
    try:
        for setup, angle, bound in _points(settings):
            if setup not in runners:
                runners[setup] = setup.runner()
            trials += _search(runners[setup], angle, bound, settings.resolution,
                              settings.bracket_factor, settings.max_force)  # fmt: skip
    finally:
        for runner in runners.values():
            runner.close()
    return trials, time.perf_counter() - t0


def _pool_point(setup: TrialSetup, *search: float) -> int:
    """One point's whole search in a pool worker (its runner kept for the next points)."""
    return _search(runner_for(setup), *search)


def _pool(settings: SweepSettings, workers: int) -> tuple[int, float]:
    """(trials, wall time [s], pool start and shut-down included) of the map on a plain
    process pool of ``workers`` spawned processes, one task per point."""
    t0 = time.perf_counter()
    points = _points(settings)
    with ProcessPoolExecutor(
        workers, mp_context=multiprocessing.get_context("spawn"), initializer=import_trials
    ) as pool:  # fmt: skip
        futures = [
            pool.submit(_pool_point, setup, angle, bound, settings.resolution,
                        settings.bracket_factor, settings.max_force)
            for setup, angle, bound in points
        ]  # fmt: skip
        trials = sum(f.result() for f in futures)
    return trials, time.perf_counter() - t0


def measure(quick: bool = False, workers: Sequence[int] = (1, 2)) -> dict[str, Any]:
    """Trials/s of the direct run and of local clusters of ``workers`` processes.

    Returns:
        ``direct`` and ``workers_<n>`` entries (``trials``, ``wall_s``, ``trials_per_s``; the
        engine runs also ``startup_s``), ``speedup_<n>_workers`` against 1 worker, and
        ``engine_overhead_ms_per_trial`` (1 worker, start-up excluded, against direct).
    """
    settings = bench_settings(quick)
    trials, wall = _direct(settings)
    out: dict[str, Any] = {
        "map": {"controller": "orthogonal", "phase": "start",
                "directions": list(settings.directions), "resolution_n": settings.resolution},
        "direct": {"trials": trials, "wall_s": round(wall, 3),
                   "trials_per_s": round(trials / wall, 3)},
    }  # fmt: skip
    for n in workers:
        pool_trials, pool_wall = _pool(settings, n)
        out[f"pool_{n}"] = {"trials": pool_trials, "wall_s": round(pool_wall, 3),
                            "trials_per_s": round(pool_trials / pool_wall, 3)}  # fmt: skip
        t0 = time.perf_counter()
        doc = run_sweep(
            settings, EngineConfig(workers=n), progress=Progress(mode="off")
        )
        wall_n = time.perf_counter() - t0
        out[f"workers_{n}"] = {
            "trials": doc["trials"],
            "wall_s": round(wall_n, 3),
            "startup_s": round(doc["engine_start_s"], 3),
            "close_s": round(doc["engine_close_s"], 3),
            "trials_per_s": round(doc["trials"] / wall_n, 3),
        }
        # > 0: the engine is slower than the plain pool by that fraction of the pool's rate.
        out[f"slower_than_pool_{n}"] = round(
            1.0 - out[f"workers_{n}"]["trials_per_s"] / out[f"pool_{n}"]["trials_per_s"], 3
        )
    one = out.get("workers_1")
    if one is not None:
        steady = one["wall_s"] - one["startup_s"] - one["close_s"]
        out["engine_overhead_ms_per_trial"] = round(1e3 * (steady - wall) / trials, 2)
        for n in workers:
            if n != 1:
                out[f"speedup_{n}_workers"] = round(
                    out[f"workers_{n}"]["trials_per_s"] / one["trials_per_s"], 3
                )
    return out


def format_bench(result: dict[str, Any]) -> str:
    """The benchmark as a few lines of text."""
    lines = [f"sweep benchmark: {result['map']}"]
    runs = (k for k in result if k.startswith(("pool_", "workers_")))
    for key in ("direct", *runs):
        r = result[key]
        extra = (f", cluster start {r['startup_s']:.2f} s, close {r['close_s']:.2f} s"
                 if "startup_s" in r else "")  # fmt: skip
        lines.append(f"  {key:<10s} {r['trials']} trials in {r['wall_s']:.2f} s: "
                     f"{r['trials_per_s']:.2f} trials/s{extra}")  # fmt: skip
    for key, value in result.items():
        if key.startswith("slower_than_pool_"):
            lines.append(f"  Dask with {key.rsplit('_', 1)[1]} worker(s) against the plain "
                         f"pool: {100 * value:+.1f} % slower")  # fmt: skip
    if "engine_overhead_ms_per_trial" in result:
        lines.append(f"  engine overhead per trial (1 worker, start-up and close excluded): "
                     f"{result['engine_overhead_ms_per_trial']:.1f} ms")  # fmt: skip
    for key, value in result.items():
        if key.startswith("speedup_"):
            lines.append(f"  {key}: {value:.2f}")
    return "\n".join(lines)
