"""How fast the sweep runs: trials per second with 1 and 2 local workers, and what the engine
costs per trial against two floors measured in the same run.

The map is small and fixed (``orthogonal``, phase ``start``, 8 directions, 0.5 N; about 65
trials), so that the numbers compare between runs and machines. Each engine run starts its
local cluster (its start-up and close times are reported apart and counted in the wall time,
since a user waits for them too). The engine and the pool are run ``repeats`` times each, in
pairs next to each other, the order alternating (pool first, then engine first, ...): the speed
of a shared machine drifts by 10-30 % within a minute here, so a ratio of one run of each
measures the drift as much as the engine; each pair's ratio and their median are reported. The
floors:

* ``direct``: the same searches one after the other in this process, one
  :class:`~apc_controller.sweep.trial.PushTrialRunner` per phase, no engine;
* ``pool_<n>``: a plain process pool (:class:`concurrent.futures.ProcessPoolExecutor`, ``n``
  spawned processes that import the trial modules first, as the cluster's workers do), one task
  per point running the point's whole search in its worker, the design of the sweep's pool
  before Dask (one result per point: nothing kept of a point's trials until it ends, no
  resume, no retry). It lives here only, as the yardstick of the engine.

Both are timed in three parts, start-up (until every worker has loaded the trial modules),
run (until the last point's result) and close: the wall-time ratio is what a user waits for on
this small map, the run ratio the engine's cost per trial (the fixed costs of a run are a few
per cent of a map of minutes).
"""

from __future__ import annotations

import multiprocessing
import statistics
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


def _pool_worker_ready(ready: Any) -> None:
    """A pool worker's start: the trial modules loaded, then wait until every worker is (as
    the engine waits for its workers before the first point)."""
    import_trials()
    ready.wait()


def _pool(settings: SweepSettings, workers: int) -> dict[str, Any]:
    """The map on a plain process pool of ``workers`` spawned processes, one task per point:
    ``trials``, ``wall_s`` (all included), ``startup_s`` (until every worker has loaded the
    trial modules), ``run_s`` (from then to the last point's result) and ``close_s``."""
    t0 = time.perf_counter()
    points = _points(settings)
    context = multiprocessing.get_context("spawn")
    ready = context.Barrier(workers + 1)
    t_pool = time.perf_counter()
    with ProcessPoolExecutor(
        workers, mp_context=context, initializer=_pool_worker_ready, initargs=(ready,)
    ) as pool:  # fmt: skip
        futures = [
            pool.submit(_pool_point, setup, angle, bound, settings.resolution,
                        settings.bracket_factor, settings.max_force)
            for setup, angle, bound in points
        ]  # fmt: skip
        ready.wait(timeout=120.0)
        t_ready = time.perf_counter()
        trials = sum(f.result() for f in futures)
        t_done = time.perf_counter()
    t_end = time.perf_counter()
    return {"trials": trials, "wall_s": t_end - t0, "startup_s": t_ready - t_pool,
            "run_s": t_done - t_ready, "close_s": t_end - t_done}  # fmt: skip


def _engine(settings: SweepSettings, workers: int) -> dict[str, Any]:
    """The map on the sweep's engine (``run_sweep`` on a local cluster of ``workers``
    processes, started and closed inside): ``trials``, ``wall_s``, ``startup_s``, ``run_s``
    (the first point submitted -> the last point's result) and ``close_s``."""
    t0 = time.perf_counter()
    doc = run_sweep(settings, EngineConfig(workers=workers), progress=Progress(mode="off"))
    return {
        "trials": doc["trials"],
        "wall_s": time.perf_counter() - t0,
        "startup_s": doc["engine_start_s"],
        "run_s": doc["engine_run_s"],
        "close_s": doc["engine_close_s"],
    }


def _rate(run: dict[str, Any]) -> float:
    """Trials per second of wall time, start-up and close included."""
    return float(run["trials"] / run["wall_s"])


def _run_rate(run: dict[str, Any]) -> float:
    """Trials per second once the workers are up, until the last result."""
    return float(run["trials"] / run["run_s"])


def _summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The median run of ``runs`` (same map each time), and every run's wall time."""
    out: dict[str, Any] = {"trials": runs[0]["trials"]}
    for key in ("wall_s", "startup_s", "run_s", "close_s"):
        if key in runs[0]:
            out[key] = round(statistics.median(r[key] for r in runs), 3)
    out["trials_per_s"] = round(out["trials"] / out["wall_s"], 3)
    out["runs_wall_s"] = [round(r["wall_s"], 3) for r in runs]
    return out


#: Pairs (pool, engine) run per cluster size by default: 3, and `TARGET_PAIRS` for the size
#: issue 16's target is set at (2 workers). The per-trial ratio of one pair of this map spreads
#: over -29 .. +25 % here (nine pairs at 2 workers, 2026-12-25: median -0.2 %; ten pairs on
#: 2026-12-24: median 5.1 %); the median of three moved between -14 and +12 % from one
#: `make bench` to the next, more than the 5 % it is judged against.
DEFAULT_PAIRS = 3
TARGET_PAIRS = {2: 7}


def measure(
    quick: bool = False, workers: Sequence[int] = (1, 2), repeats: int | None = None
) -> dict[str, Any]:
    """Trials/s of the direct run, of plain pools and of local clusters of ``workers`` processes.

    Args:
        quick: the 4-direction map, one run of each.
        workers: the cluster (and pool) sizes to measure.
        repeats: runs of the pool and of the engine per size (default `DEFAULT_PAIRS`, or the
            size's `TARGET_PAIRS`; 1 with ``quick``).

    Returns:
        ``direct``, ``pool_<n>`` and ``workers_<n>`` entries (the median run: ``trials``,
        ``wall_s``, ``startup_s``, ``run_s``, ``close_s``, ``trials_per_s`` of the wall time,
        every run's ``runs_wall_s``), ``slower_than_pool_<n>`` (the median over the pairs of
        ``1 - engine rate / pool rate``, wall time; ``_runs``: each pair's),
        ``per_trial_slower_than_pool_<n>`` (the same on ``run_s``: start-up and close, which
        are per run, left out on both sides), ``speedup_<n>_workers`` against 1 worker, and
        ``engine_overhead_ms_per_trial`` (1 worker's ``run_s`` against direct).
    """
    if repeats is not None and int(repeats) < 1:
        raise ValueError(f"repeats={repeats} must be >= 1")

    def pair_count(n: int) -> int:
        if repeats is not None:
            return int(repeats)
        return 1 if quick else TARGET_PAIRS.get(n, DEFAULT_PAIRS)

    settings = bench_settings(quick)
    trials, wall = _direct(settings)
    out: dict[str, Any] = {
        "map": {"controller": "orthogonal", "phase": "start",
                "directions": list(settings.directions), "resolution_n": settings.resolution},
        "repeats": {str(n): pair_count(n) for n in workers},
        "direct": {"trials": trials, "wall_s": round(wall, 3),
                   "trials_per_s": round(trials / wall, 3)},
    }  # fmt: skip
    for n in workers:
        pools: list[dict[str, Any]] = []
        engines: list[dict[str, Any]] = []
        for r in range(pair_count(n)):
            first, second = ((pools, _pool), (engines, _engine))[:: 1 if r % 2 == 0 else -1]
            for runs, run in (first, second):
                runs.append(run(settings, n))
        out[f"pool_{n}"] = _summary(pools)
        out[f"workers_{n}"] = _summary(engines)
        # > 0: the engine is slower than the plain pool run next to it, by that fraction;
        # per trial: start-up and close left out on both sides (they are per run).
        for name, rate in (("slower_than_pool", _rate), ("per_trial_slower_than_pool", _run_rate)):
            pairs = [1.0 - rate(e) / rate(p) for p, e in zip(pools, engines, strict=True)]
            out[f"{name}_{n}"] = round(statistics.median(pairs), 3)
            out[f"{name}_{n}_runs"] = [round(x, 3) for x in pairs]
    one = out.get("workers_1")
    if one is not None:
        out["engine_overhead_ms_per_trial"] = round(1e3 * (one["run_s"] - wall) / trials, 2)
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
        extra = (f", start {r['startup_s']:.2f} s, run {r['run_s']:.2f} s, close "
                 f"{r['close_s']:.2f} s" if "startup_s" in r else "")  # fmt: skip
        walls = r.get("runs_wall_s", [])
        spread = (f" (median of {', '.join(f'{w:.2f}' for w in walls)} s)"
                  if len(walls) > 1 else "")  # fmt: skip
        lines.append(f"  {key:<10s} {r['trials']} trials in {r['wall_s']:.2f} s{spread}: "
                     f"{r['trials_per_s']:.2f} trials/s{extra}")  # fmt: skip
    for key, value in result.items():
        for name, what in (("slower_than_pool_", "wall time"),
                           ("per_trial_slower_than_pool_", "per trial, start-up and close "
                            "left out")):  # fmt: skip
            if key.startswith(name) and not key.endswith("_runs"):
                pairs = ", ".join(f"{100 * x:+.1f}" for x in result.get(f"{key}_runs", []))
                workers = key.rsplit("_", 1)[1]
                lines.append(f"  Dask with {workers} worker(s) against the plain pool ({what}): "
                             f"{100 * value:+.1f} % slower (pairs: {pairs} %)")  # fmt: skip
    if "engine_overhead_ms_per_trial" in result:
        overhead = result["engine_overhead_ms_per_trial"]
        lines.append(f"  engine overhead per trial (1 worker, start-up and close excluded, "
                     f"against direct): {overhead:.1f} ms")  # fmt: skip
    for key, value in result.items():
        if key.startswith("speedup_"):
            lines.append(f"  {key}: {value:.2f}")
    return "\n".join(lines)
