"""The map through the ROS stack: re-run points with ``apc_bringup`` and compare.

``--verify-ros N`` re-runs N points of a finished map through the ROS stack (``apc_bringup``
with a generated scenario, read back from its bag) at the found force and at +0.5 N, and
compares the verdicts and the joint trajectories (up to the failure) with the offline runs of
the same pushes; a bringup that fails is reported with its reason, the sweep's results stay.
"""

from __future__ import annotations

import copy
import math
import shutil
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from apc_controller.loop import OfflineLog
from apc_controller.survival import SurvivalConfig, survives
from apc_controller.sweep.progress import log
from apc_controller.sweep.settings import direction_key, load_base
from apc_controller.sweep.trial import PushTrialRunner, force_vector
from apc_controller.sweep.variants import (
    ESTIMATE_PARAMETER,
    ControllerVariant,
    estimate_field,
    variant_table,
)
from msg_tools.errors import ApcError
from sim_bridge.push import Push

__all__ = ["log_from_bag", "pick_verify_points", "run_bringup", "verify_ros", "verify_scenario"]

VERIFY_EXTRA_FORCE = 0.5  # [N] the "fails" point of --verify-ros, above the found force
VERIFY_MARGIN = 0.5  # [s] ROS runs go this long past the recovery check time


def _nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return out


def verify_scenario(
    base_path: str | Path,
    variant: ControllerVariant,
    push: Push,
    duration: float,
    max_force: float,
) -> dict[str, Any]:
    """A scenario document: the base file with this controller and a single push.

    The base file's sections are kept (so the ROS nodes read what the offline sweep read);
    the controller's ``mode``/``apc.method``/estimate/``balance.method`` are set, the schedule
    is replaced by the
    push, the sim's ``max_push_force`` and the disturbance node's ``max_force`` raised to admit
    it (to ``max_force`` [N]) and ``bringup.duration`` set.
    """
    doc = yaml.safe_load(Path(base_path).read_text()) or {}
    doc = copy.deepcopy(doc)
    sim = doc.setdefault("sim", {}).setdefault("ros__parameters", {})
    sim["max_push_force"] = float(max(sim.get("max_push_force", 50.0), max_force))
    ctrl = doc.setdefault("apc_controller", {}).setdefault("ros__parameters", {})
    ctrl["mode"] = variant.mode
    flat: dict[str, Any] = {}
    if variant.method is not None:
        flat["apc.method"] = variant.method
    if estimate_field() is not None:
        flat[ESTIMATE_PARAMETER] = bool(variant.estimate)
    flat["balance.method"] = variant.balance
    for group, values in _nest(flat).items():
        target = ctrl.setdefault(group, {})
        target.update(values)
    dist = doc.setdefault("disturbance", {}).setdefault("ros__parameters", {})
    # The disturbance node checks the force against its own limit too.
    dist["max_force"] = float(max(dist.get("max_force", 10.0), max_force))
    dist["schedule"] = {
        "names": ["sweep"],
        "sweep": {
            "link": push.link,
            "force": [float(x) for x in push.force],
            "offset": [float(x) for x in push.offset],
            "start": float(push.start),
            "duration": float(push.duration),
        },
    }
    doc.setdefault("bringup", {}).setdefault("ros__parameters", {})["duration"] = float(duration)
    return doc


def log_from_bag(bag_dir: Path, joints: Sequence[str], dt: float) -> OfflineLog:
    """The survival inputs of a ROS run, from its bag as the report reads it
    (`apc_controller.report.bag.load_bag`: header stamps, joints reordered by name, cut to the
    window every per-step topic covers).

    ``q`` and ``q_ref`` on the steps that have both and a foot pose, the tilt from
    ``/sim/foot_pose``, ``fallen`` from the simulator's ``/sim/fall`` (stamped with the fall),
    true from the first fall on.

    Raises:
        ApcError: the bag cannot be read or lacks a topic (the message says which).
    """
    from apc_controller.report.bag import load_bag

    run = load_bag(bag_dir)
    for series, topic in ((run.q_ref, "/apc/reference"), (run.tilt, "/sim/foot_pose")):
        if series is None or not len(series):
            raise ApcError(f"{bag_dir}: no messages on {topic}")
    missing = [j for j in joints if j not in run.joints]
    if missing:
        raise ApcError(f"{bag_dir}: no joint(s) {missing} in /joint_states")
    cols = [run.joints.index(j) for j in joints]
    tilt_at = {round(t / dt): x for t, x in zip(run.t_tilt, run.tilt, strict=True)}
    rows = [i for i, t in enumerate(run.t)
            if round(t / dt) in tilt_at and np.all(np.isfinite(run.q_ref[i]))]
    if not rows:
        raise ApcError(f"{bag_dir}: no step with joint state, reference and foot pose")
    t = run.t[rows]
    q, q_ref = run.q[rows][:, cols], run.q_ref[rows][:, cols]
    tilt = np.array([tilt_at[round(x / dt)] for x in t])
    fall_time = run.sim_fall_time if run.sim_fall_time is not None else math.inf
    n, count = len(joints), len(rows)
    nan2 = np.full((count, 2), np.nan)
    return OfflineLog(
        mode="ros",
        dt=dt,
        t=t,
        q=q,
        v=np.full((count, n), np.nan),
        q_ref=q_ref,
        tau=np.full((count, n), np.nan),
        zmp_measured=nan2,
        zmp_model=nan2.copy(),
        active=np.zeros(count, dtype=bool),
        saturated=np.zeros((count, n), dtype=bool),
        status=np.array(["ros"] * count, dtype=object),
        foot_tilt=tilt,
        fallen=t >= fall_time - 0.5 * dt,
        push_force=np.zeros((count, 3)),
        zmp_contact=nan2.copy(),
        step_time=np.zeros(count),
    )


def _bringup_command() -> list[str]:
    script = Path(sys.executable).with_name("apc_bringup")
    if script.is_file():
        return [str(script)]
    found = shutil.which("apc_bringup")
    return [found] if found else [sys.executable, "-m", "apc_controller.bringup"]


def run_bringup(
    cmd: Sequence[str], run_dir: Path, timeout: float, attempts: int = 2
) -> tuple[str | None, float]:
    """Run one ``apc_bringup`` command; retry once if it fails (its start-up times out on a
    loaded machine). Its output goes to ``run_dir/bringup.log``.

    Returns:
        (None or the reason of the last failure, wall time of the last attempt [s]).
    """
    error: str | None = None
    wall = 0.0
    for attempt in range(attempts):
        shutil.rmtree(run_dir / "run", ignore_errors=True)  # bringup refuses an existing bag
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(list(cmd), capture_output=True, text=True, timeout=timeout)
        except (OSError, subprocess.TimeoutExpired) as exc:
            error = f"apc_bringup did not run: {exc}"
            wall = time.perf_counter() - t0
            continue
        wall = time.perf_counter() - t0
        with open(run_dir / "bringup.log", "a") as out:
            out.write(f"--- attempt {attempt + 1}: {' '.join(cmd)}\n{proc.stdout}{proc.stderr}")
        if proc.returncode == 0:
            return None, wall
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
        error = f"apc_bringup exit {proc.returncode}: " + " | ".join(tail)
        if attempt + 1 < attempts:
            log(f"  failed ({error[:120]}...), retrying")
    return error, wall


def pick_verify_points(doc: Mapping[str, Any], count: int) -> list[dict[str, Any]]:
    """``count`` points spread over controllers, phases and directions (deterministic)."""
    recs = [
        doc["results"][c][phase][direction_key(a)]
        for c in doc["results"]
        for phase in doc["settings"]["phases"]
        for a in doc["settings"]["directions"]
    ]
    recs = [r for r in recs if r["fail_force"] is not None and not r["baseline_failed"]]
    if count <= 0 or not recs:
        return []
    step = len(recs) / count
    picked = []
    for i in range(min(count, len(recs))):
        picked.append(recs[int(i * step + 0.37 * step) % len(recs)])  # spread, not all at 0°
    return picked


def verify_ros(
    doc: dict[str, Any], count: int, output: Path, timeout_factor: float = 6.0
) -> dict[str, Any]:
    """Re-run ``count`` points through ``apc_bringup`` at F (expect survive) and F + 0.5 N
    (expect fail); compare with the offline verdicts of the same pushes. Never raises: a
    failing bringup or an unreadable bag is reported per run with its reason."""
    settings = doc["settings"]
    survival = SurvivalConfig(**settings["survival"])
    scenario = load_base(settings["scenario"])
    sim = replace(
        scenario.sim, max_push_force=max(scenario.sim.max_push_force, settings["max_force"])
    )
    table = variant_table()
    out_root = output / "verify_ros"
    out_root.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    failures: list[str] = []
    cmd0 = _bringup_command()
    for i, rec in enumerate(pick_verify_points(doc, count)):
        variant = table.get(rec["controller"])
        if variant is None:
            failures.append(f"{rec['controller']}: not available any more")
            continue
        config = variant.apply(scenario.controller)
        phase_t = settings["phases"][rec["phase"]]
        with PushTrialRunner(
            sim, config, phase_t, survival, settings["push_link"], settings["push_offset"],
            settings["push_duration"],
        ) as runner:  # fmt: skip
            forces = (("found", rec["force"]), ("above", rec["force"] + VERIFY_EXTRA_FORCE))
            for label, force in forces:
                vec = force_vector(rec["direction_deg"], force)
                offline, off_log = runner.trial(vec, early_stop=False)
                push = runner.push(vec)
                # 0.5 s past the check time: a bag may lose its last messages at shutdown.
                check = push.end_step(runner.dt) * runner.dt + survival.recovery_time
                duration = check + VERIFY_MARGIN
                row: dict[str, Any] = {
                    "controller": rec["controller"],
                    "phase": rec["phase"],
                    "direction_deg": rec["direction_deg"],
                    "force": force,
                    "which": label,
                    "expected": "survive" if label == "found" else "fail",
                    "offline": offline.reason,
                    "offline_verdict": offline.to_dict(),
                }
                run_dir = out_root / f"{i:02d}_{rec['controller']}_{rec['phase']}_"
                run_dir = Path(f"{run_dir}{rec['direction_deg']:g}_{label}")
                shutil.rmtree(run_dir, ignore_errors=True)
                run_dir.mkdir(parents=True)
                scen_path = run_dir / "scenario.yaml"
                scen = verify_scenario(settings["scenario"], variant, push, duration, force + 1.0)
                scen_path.write_text(yaml.safe_dump(scen, sort_keys=False))
                cmd = [*cmd0, str(scen_path), "--duration", f"{duration:g}", "--output",
                       str(run_dir / "run"), "--mode", variant.mode]  # fmt: skip
                log(f"ROS {i + 1}/{count} {label}: {' '.join(cmd)}")
                error, wall = run_bringup(cmd, run_dir, timeout_factor * duration + 120.0)
                row["ros_wall_time_s"] = wall
                if error is not None:
                    row["ros"] = "error"
                    row["error"] = error
                    rows.append(row)
                    failures.append(error)
                    continue
                try:
                    ros_log = log_from_bag(run_dir / "run" / "bag", config.joints, runner.dt)
                except Exception as exc:  # missing module, bag or topic: say so, go on
                    row["ros"] = "error"
                    row["error"] = f"cannot read the ROS run's bag: {type(exc).__name__}: {exc}"
                    rows.append(row)
                    failures.append(row["error"])
                    continue
                verdict = survives(ros_log, push, survival)
                row["ros"] = verdict.reason
                row["ros_verdict"] = verdict.to_dict()
                row["agree"] = verdict.survived == offline.survived
                # Compare the trajectories up to the offline failure (after a fall they are
                # chaotic) and up to the check time.
                until = offline.failure_time if offline.failure_time is not None else check
                common = {
                    round(t / runner.dt): i for i, t in enumerate(off_log.t) if t <= until + 1e-9
                }
                pairs = [(common[round(t / runner.dt)], j) for j, t in enumerate(ros_log.t)
                         if round(t / runner.dt) in common]  # fmt: skip
                if pairs:
                    a = off_log.q[[i_ for i_, _ in pairs]]
                    b = ros_log.q[[j for _, j in pairs]]
                    row["max_q_difference"] = float(np.max(np.abs(a - b)))
                    row["compared_steps"] = len(pairs)
                    row["compared_until"] = until
                rows.append(row)
    ran = [r for r in rows if r.get("ros") not in (None, "error")]
    agree = sum(bool(r.get("agree")) for r in ran)
    if not rows:
        summary = "no point to verify"
    elif not ran:
        summary = (
            f"ROS verification unavailable: none of {len(rows)} runs completed "
            f"(first error: {failures[0] if failures else 'unknown'})"
        )
    else:
        summary = (
            f"{agree}/{len(ran)} ROS runs agree with the offline verdict "
            f"({len(rows) - len(ran)} runs failed to run)"
        )
    log(summary)
    return {"summary": summary, "points": rows, "errors": failures}
