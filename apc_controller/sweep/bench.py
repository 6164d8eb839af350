"""How fast the sweep runs: trials per second with 1 and 2 local workers, and what the engine
costs per trial against the same trials run one after the other in this process.

The map is small and fixed (``orthogonal``, phase ``start``, 8 directions, 0.5 N; about 65
trials), so that the numbers compare between runs and machines. Each engine run starts its
local cluster (its start-up time is reported apart and counted in the wall time, since a user
waits for it too). The direct run is the floor: the same searches with a
:class:`~apc_controller.sweep.trial.PushTrialRunner` per point, no engine, one process.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from apc_controller.sweep.bounds import capture_point_table
from apc_controller.sweep.engine import EngineConfig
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
from apc_controller.sweep.trial import PushTrialRunner, force_vector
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


def _direct(settings: SweepSettings) -> tuple[int, float]:
    """(trials, wall time [s]) of the map run point by point in this process."""
    t0 = time.perf_counter()
    scenario = load_base(settings.scenario)
    sim = sweep_sim_config(scenario.sim, settings)
    survival = replace(settings.survival, sim_fall_tilt_deg=sim.fall_tilt_deg)
    bounds = capture_point_table(scenario.controller, settings)
    table = variant_table()
    trials = 0
    for name in settings.controllers:
        config = table[name].apply(scenario.controller)
        for phase, t in settings.phases.items():
            with PushTrialRunner(
                sim, config, t, survival, settings.push_link, settings.push_offset,
                settings.push_duration,
            ) as runner:  # fmt: skip
                for angle in settings.directions:
                    bound = bounds[phase]["directions"][direction_key(angle)]["force"]

                    def trial(force: float, angle: float = angle) -> Any:
                        return runner.trial(force_vector(angle, force))[0]

                    result = find_max_force(
                        trial, bound, settings.resolution, settings.bracket_factor,
                        settings.max_force,
                    )  # fmt: skip
                    trials += len(result.trials)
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
        t0 = time.perf_counter()
        doc = run_sweep(
            settings, EngineConfig(workers=n), progress=Progress(mode="off")
        )
        wall_n = time.perf_counter() - t0
        out[f"workers_{n}"] = {
            "trials": doc["trials"],
            "wall_s": round(wall_n, 3),
            "startup_s": round(doc["engine_start_s"], 3),
            "trials_per_s": round(doc["trials"] / wall_n, 3),
        }
    one = out.get("workers_1")
    if one is not None:
        steady = one["wall_s"] - one["startup_s"]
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
    for key in ("direct", *(k for k in result if k.startswith("workers_"))):
        r = result[key]
        extra = f", cluster start {r['startup_s']:.2f} s" if "startup_s" in r else ""
        lines.append(f"  {key:<10s} {r['trials']} trials in {r['wall_s']:.2f} s: "
                     f"{r['trials_per_s']:.2f} trials/s{extra}")  # fmt: skip
    if "engine_overhead_ms_per_trial" in result:
        lines.append(f"  engine overhead per trial (1 worker, start-up excluded): "
                     f"{result['engine_overhead_ms_per_trial']:.1f} ms")  # fmt: skip
    for key, value in result.items():
        if key.startswith("speedup_"):
            lines.append(f"  {key}: {value:.2f}")
    return "\n".join(lines)
