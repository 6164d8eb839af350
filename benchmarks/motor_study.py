"""The paper's experiment behind a motor model: what the actuator's response does (issue 15, 6).

``python -m benchmarks.motor_study [--output DIR]`` runs ``config/paper_squat.yaml`` offline
(:func:`apc_controller.loop.run_offline`, no ROS) with ``id`` and ``apc`` for each actuator time
constant T (``SimConfig.actuator_time_constant``) and each pure delay, nothing else changed (no
gain, model or push is tuned), and measures per run:

- whether the robot stays up (the simulator's ``fallen``; the run stops at the first fall) and
  the largest foot tilt;
- tracking: RMS of |q - q_r| over steps and joints, and the largest error [rad];
- the ZMP from the contact forces, from 10 ms on (on steps 1-2 PyBullet settles the sole and
  the contact CoP sits at the toe corner, (0.10, 0.05) m, whatever the actuator): the share of
  samples inside the support polygon, the largest distance outside it [mm] (a contact CoP
  cannot leave the sole by more than PyBullet's contact margin: when the ZMP reaches the edge
  the foot rotates instead) and the share of samples within 1 mm of an edge; and the model ZMP
  of the torques commanded (``zmp_model``, after the projection): the share of steps it is
  outside (JSON: also its largest distance and 99th percentile);
- for each push of the schedule (dist 1-3 of the paper): the steps on which the projection
  (APC) is active within 1 s of the push start, and the delay from the start to the first one;
  the closest the measured and the model ZMP come to an edge line in that window [mm] (second
  table, ``id`` runs: the model ZMP of the plain command is what the switch tests, Eq. 22);
  and the active steps outside those windows. The same ``apc`` run without any push
  (``apc, no push``) counts the activations the loop makes on its own in the same windows.

It prints a markdown table (the one in README "The paper's motor") and writes
``DIR/motor_study.json`` with every number, the machine and the commit.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from apc_controller.loop import OfflineLog, run_offline
from apc_controller.polygon import SupportPolygon
from apc_controller.scenario import Scenario
from apc_controller.sweep.store import provenance
from benchmarks.machine import describe, machine_info
from msg_tools.paths import share_file

#: Time constants of the study [s] (0 = the ideal torque source of the other results).
TIME_CONSTANTS = (0.0, 0.005, 0.01, 0.02, 0.03, 0.04, 0.05, 0.1)
#: Pure delays [s] (with T = 0), for comparison: a lag is not only a delay.
DELAYS = (0.005, 0.02, 0.05)
#: Distance to the polygon's boundary within which a measured ZMP counts as on the edge [m].
EDGE_BAND = 1e-3
#: The measured ZMP counts from this time on [s]: on the first two steps PyBullet settles the
#: sole onto the ground and the contact CoP sits at the toe corner.
SETTLE = 0.01
#: Window after a push start in which an activation counts for that push [s].
PUSH_WINDOW = 1.0


def distance_outside(polygon: SupportPolygon, points: np.ndarray) -> np.ndarray:
    """(K,) distance [m] of each point (K, 2) to the polygon (0 inside, NaN for NaN)."""
    out = np.full(len(points), np.nan)
    for i, point in enumerate(points):
        if np.all(np.isfinite(point)):
            out[i] = float(np.linalg.norm(point - polygon.closest_point(point)))
    return out


def edge_margin(polygon: SupportPolygon, points: np.ndarray) -> np.ndarray:
    """(K,) distance [m] of each point (K, 2) inside the nearest edge line (< 0 outside it;
    NaN for NaN): how far the point is from switching the projection on."""
    return -np.max(points @ polygon.normals.T - polygon.offsets, axis=1)


def measure(log: OfflineLog, scenario: Scenario) -> dict[str, Any]:
    """The study's numbers of one run (see the module docstring)."""
    dt = log.dt
    polygon = SupportPolygon.from_flat(scenario.controller.support_polygon)
    fell = log.ever_fallen()
    err = log.tracking_error
    k = np.rint(log.t / dt).astype(int)
    settled = k >= int(round(SETTLE / dt))
    zmp = np.where(settled[:, None], log.zmp_contact, np.nan)
    finite = np.all(np.isfinite(zmp), axis=1)
    outside = distance_outside(polygon, zmp)
    margin = edge_margin(polygon, zmp)
    on_edge = margin[finite] < EDGE_BAND
    outside_model = distance_outside(polygon, log.zmp_model)
    margin_model = edge_margin(polygon, log.zmp_model)
    in_windows = np.zeros(len(log), dtype=bool)
    pushes = []
    for push in scenario.pushes:
        start = int(round(push.start / dt))
        window = (k >= start) & (k < start + int(round(PUSH_WINDOW / dt)))
        in_windows |= window
        active = np.flatnonzero(window & log.active)
        pushes.append(
            {
                "start_s": push.start,
                "link": push.link,
                "force": list(push.force),
                "reached": bool(np.any(k >= start)),
                "apc_steps": int(len(active)),
                "first_active_after_s": (
                    round(float((k[active[0]] - start) * dt), 6) if len(active) else None
                ),
                "max_zmp_outside_mm": _mm(np.nanmax(outside[window], initial=0.0)),
                "zmp_min_margin_mm": _mm(np.nanmin(margin[window], initial=np.inf)),
                "model_zmp_min_margin_mm": _mm(np.nanmin(margin_model[window], initial=np.inf)),
            }
        )
    return {
        "fell": fell,
        "fall_time_s": float(log.t[np.argmax(log.fallen)]) if fell else None,
        "steps": len(log),
        "max_tilt_deg": round(math.degrees(log.max_tilt()), 4),
        "rms_tracking_error_rad": round(float(np.sqrt(np.mean(err**2))), 5),
        "max_tracking_error_rad": round(float(np.max(err)), 4),
        "max_tracking_error_joint": scenario.controller.joints[int(np.argmax(err) % err.shape[1])],
        "zmp_inside_fraction": round(float(np.mean(outside[finite] == 0.0)), 5),
        "max_zmp_outside_mm": _mm(np.nanmax(outside, initial=0.0)),
        "zmp_on_edge_fraction": round(float(np.mean(on_edge)), 5),
        "max_model_zmp_outside_mm": _mm(np.nanmax(outside_model, initial=0.0)),
        "model_zmp_outside_fraction": round(float(np.mean(outside_model > 0.0)), 5),
        "zmp_x_range_m": _range(zmp[:, 0]),
        "zmp_y_range_m": _range(zmp[:, 1]),
        "model_zmp_outside_mm_p99": _mm(np.nanpercentile(outside_model, 99)),
        "apc_steps": int(np.sum(log.active)),
        "apc_steps_outside_push_windows": int(np.sum(log.active & ~in_windows)),
        "saturated_fraction": round(float(np.mean(np.any(log.saturated, axis=1))), 5),
        "pushes": pushes,
    }  # fmt: skip


def _range(x: np.ndarray) -> list[float]:
    return [round(float(np.nanmin(x)), 4), round(float(np.nanmax(x)), 4)]


def _mm(x: float) -> float:
    return round(float(x) * 1e3, 3)


#: The runs of each actuator setting: (label, controller mode, with the scenario's pushes).
RUNS = (("id", "id", True), ("apc", "apc", True), ("apc, no push", "apc", False))


def run_study(
    scenario: Scenario,
    time_constants: tuple[float, ...] = TIME_CONSTANTS,
    delays: tuple[float, ...] = DELAYS,
) -> list[dict[str, Any]]:
    """Every (actuator, run) of the study: a list of rows (actuator settings + numbers)."""
    settings = [(t, 0.0) for t in time_constants] + [(0.0, d) for d in delays]
    rows = []
    for time_constant, delay in settings:
        sim = replace(scenario.sim, actuator_time_constant=time_constant, actuator_delay=delay)
        q = {}
        for label, mode, pushed in RUNS:
            config = replace(scenario.controller, mode=mode)
            pushes = scenario.pushes if pushed else ()
            wall = time.perf_counter()
            log = run_offline(sim, config, pushes, scenario.duration, stop_on_fall=True)
            q[label] = log.q
            row = {"time_constant_s": time_constant, "delay_s": delay, "run": label, "mode": mode}
            row.update(measure(log, scenario))
            row["wall_s"] = round(time.perf_counter() - wall, 2)
            if label == "apc":
                same = q["id"].shape == log.q.shape and np.array_equal(q["id"], log.q)
                row["bit_identical_to_id"] = bool(same)
            rows.append(row)
    return rows


def _apc_cell(push: dict[str, Any]) -> str:
    if not push["reached"]:
        return "(fallen)"
    if not push["apc_steps"]:
        return "0"
    return f"{push['apc_steps']} ({push['first_active_after_s'] * 1e3:.0f} ms)"


def markdown(rows: list[dict[str, Any]]) -> str:
    """The table of the README: one line per run."""
    head = (
        "| T [s] | delay [s] | run | fell | max tilt [°] | rms / max tracking error [rad] "
        "| ZMP outside, max [mm] | ZMP on an edge | model ZMP outside "
        "| APC steps dist 1 | dist 2 | dist 3 | elsewhere |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in rows:
        fell = f"at {r['fall_time_s']:.3f} s" if r["fell"] else "no"
        pushes = [_apc_cell(p) for p in r["pushes"]] + [""] * (3 - len(r["pushes"]))
        if r["mode"] == "id":
            pushes = ["-"] * 3
        elsewhere = "-" if r["mode"] == "id" else str(r["apc_steps_outside_push_windows"])
        lines.append(
            f"| {r['time_constant_s']:g} | {r['delay_s']:g} | {r['run']} | {fell} "
            f"| {r['max_tilt_deg']:.3f} "
            f"| {r['rms_tracking_error_rad']:.4f} / {r['max_tracking_error_rad']:.3f} "
            f"({r['max_tracking_error_joint']}) "
            f"| {r['max_zmp_outside_mm']:.2f} | {100 * r['zmp_on_edge_fraction']:.2f} % "
            f"| {100 * r['model_zmp_outside_fraction']:.2f} % "
            f"| {' | '.join(pushes[:3])} | {elsewhere} |"
        )
    return "\n".join(lines)


def margin_table(rows: list[dict[str, Any]]) -> str:
    """Per push, the ``id`` runs' closest approach to an edge: measured / model ZMP [mm]."""
    lines = [
        "| T [s] | delay [s] | dist 1 | dist 2 | dist 3 |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        if r["run"] != "id":
            continue
        cells = [
            f"{p['zmp_min_margin_mm']:.1f} / {p['model_zmp_min_margin_mm']:.1f}"
            if p["reached"]
            else "(fallen)"
            for p in r["pushes"]
        ]
        lines.append(f"| {r['time_constant_s']:g} | {r['delay_s']:g} | {' | '.join(cells)} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.motor_study", description=__doc__)
    parser.add_argument("--scenario", type=Path, default=None, help="default: paper_squat.yaml")
    parser.add_argument("--output", type=Path, default=Path("runs/motor_study"))
    parser.add_argument(
        "--time-constants", type=float, nargs="*", default=list(TIME_CONSTANTS), help="[s]"
    )
    parser.add_argument("--delays", type=float, nargs="*", default=list(DELAYS), help="[s]")
    args = parser.parse_args(argv)
    path = args.scenario or share_file("config/paper_squat.yaml")
    scenario = Scenario.from_file(path)
    info = machine_info()
    started = time.strftime("%Y-%m-%d %H:%M:%S")
    rows = run_study(scenario, tuple(args.time_constants), tuple(args.delays))
    table = markdown(rows) + "\n\n" + margin_table(rows)
    print(table)
    source = provenance()
    print(f"\n{started}; {describe(info)}; commit {source.get('git_commit', '?')}")
    args.output.mkdir(parents=True, exist_ok=True)
    doc = {
        "scenario": str(path),
        "started": started,
        "machine": info,
        "source": source,
        "push_window_s": PUSH_WINDOW,
        "rows": rows,
    }
    (args.output / "motor_study.json").write_text(json.dumps(doc, indent=1) + "\n")
    (args.output / "motor_study.md").write_text(table + "\n")
    print(f"wrote {args.output / 'motor_study.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
