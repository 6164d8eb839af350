"""How late may the balance MPC's plans come? (issue 17: a planner beside the loop).

``python -m benchmarks.mpc_delay [--force 7.75] [--output DIR]`` runs one push offline (no ROS;
the push of :data:`benchmarks.core.MPC_PUSH`: sideways at the start of the squat, where the
paper's controller falls and ``mpc`` keeps the robot up) with ``balance='mpc'`` and the plans
delayed in sim time (``BalanceMpcConfig.first_plan_delay``, ``plan_delay``: a plan takes effect
that long after the state it starts from, one plan in flight), nothing else changed, and
prints per pair of delays whether the robot survives (``apc_controller.survival``), its largest
foot tilt and the MPC's replans. Two runs at a time (one per core). Writes
``DIR/mpc_delay.json`` with every number and the machine.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from benchmarks.machine import machine_info

#: (first plan, later plans) delays [s]: the README's table.
DELAYS = ((0.0, 0.0), (0.002, 0.002), (0.005, 0.005), (0.01, 0.01), (0.0, 0.03), (0.0, 0.05),
          (0.0, 0.08), (0.03, 0.0), (0.06, 0.03))  # fmt: skip


def run(first: float, later: float, force: float) -> dict:
    """One closed-loop run of the push with these delays [s] and sideways ``force`` [N]."""
    from apc_controller.balance_mpc import BalanceMpcConfig
    from apc_controller.controller import ApcController
    from apc_controller.controller_config import ControllerConfig
    from apc_controller.loop import OfflineLog, closed_loop
    from apc_controller.survival import SurvivalConfig, survives
    from benchmarks.core import MPC_PUSH
    from sim_bridge.push import Push
    from sim_bridge.simulator import SimConfig, Simulator

    sim_config = SimConfig(max_push_force=200.0)
    _, start, duration = MPC_PUSH
    push = Push("trunk", (0.0, force, 0.0), (0.0, 0.0, 0.0), start, duration)
    controller = ApcController(ControllerConfig(balance="mpc"), balance_config=BalanceMpcConfig(
        first_plan_delay=first, plan_delay=later))
    with Simulator(sim_config) as sim:
        obs = sim.reset()
        sim.add_push(push)
        rows, _ = closed_loop(sim, controller, obs, 3200)
    log = OfflineLog(mode="apc", dt=sim_config.time_step, counters=controller.counters, **rows)
    verdict = survives(log, push, SurvivalConfig(sim_fall_tilt_deg=sim_config.fall_tilt_deg))
    c = controller.balance.counters
    return {"first_plan_delay_s": first, "plan_delay_s": later, "force_n": force,
            "survived": verdict.survived, "max_tilt_deg": round(verdict.max_tilt_deg, 2),
            "replans": c.replans,
            "replan_ms_mean": round(c.solve_time_total / max(c.replans, 1) * 1e3, 1)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="benchmarks.mpc_delay", description=__doc__.split(
        "\n")[0])
    parser.add_argument("--force", type=float, default=7.75, help="sideways push [N]")
    parser.add_argument("--output", type=Path, default=Path("runs/mpc_delay"))
    args = parser.parse_args(argv)
    if not 0.0 < args.force <= 200.0:
        parser.error(f"--force={args.force} must be in (0, 200] N")
    t0 = time.monotonic()
    with ProcessPoolExecutor(2) as pool:
        rows = list(pool.map(run, *zip(*DELAYS, strict=True), [args.force] * len(DELAYS)))
    print("| first plan late by [ms] | later plans late by [ms] | verdict | tilt [°] | replans |")
    print("|---:|---:|---|---:|---:|")
    for r in rows:
        print(f"| {r['first_plan_delay_s'] * 1e3:g} | {r['plan_delay_s'] * 1e3:g} | "
              f"{'survives' if r['survived'] else 'falls'} | {r['max_tilt_deg']:.2f} | "
              f"{r['replans']} |")
    args.output.mkdir(parents=True, exist_ok=True)
    doc = {"schema": "apc_mpc_delay/1", "machine": machine_info(), "runs": rows,
           "wall_s": round(time.monotonic() - t0, 1)}
    (args.output / "mpc_delay.json").write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
