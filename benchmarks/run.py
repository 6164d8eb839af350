"""``make bench``: every stage of the 1 kHz loop against its floor, in one run (issue 6).

    python -m benchmarks.run [--output runs/bench] [--quick] [--domain-id 50] [--keep-bags]

Measures, each with its floor measured in the same run:

1. ``controller_step_us``: ApcController.step over the paper's squat with pushes (and the strong
   pushes, so that the projection is timed); floor: the Pinocchio passes of the step alone.
   ``controller_step_us_mpc`` (``mpc``): the step with ``balance='mpc'`` in the closed loop over
   one push, its replans included; floor: the paper's step on the same states.
2. ``offline_rtf``: real-time factor of ``run_offline`` (Simulator + controller, no ROS) on the
   paper scenario; floor: PyBullet stepping the same robot with constant torques.
3. ``lockstep_rtf``: sim (lockstep), controller, disturbance and recorder as processes on the
   paper scenario, median of the real-time factors of each 1 s of sim time; floor: offline_rtf.
4. ``realtime``: 60 s (``--quick``: 5 s) in realtime mode: step rate, fraction of steps answered
   in time (floor: a 1 kHz SCHED_FIFO loop doing nothing on each loop core, `benchmarks.wakeup`,
   the ticks it would lose to the machine), state -> command latency (floor: a two-process
   JointState ping-pong), messages the recorder lost.
5. ``memory``: peak RSS of each node and its growth between 10 s and 60 s of the realtime run.
6. ``growth``: controller step against the number of joints (5, 8, 12, 20: the paper's leg with
   extra joints stacked on the trunk) and sweep throughput with 1 and 2 workers.

Prints a table (value, floor, ratio, target, pass/miss) and the machine, writes
``<output>/bench.json``. Every process runs with localhost-only discovery on private domains
(``--domain-id`` .. +2) and a temporary ``ROS_LOG_DIR``, whatever the caller's environment says.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

DEFAULT_DOMAIN_ID = 50
#: The simulator's step [µs]: the budget of a state -> command round trip.
PERIOD_US = 1000.0

TARGETS = {
    "controller_step_us": "p50 <= 13, p99 <= 100",
    "controller_step_us_mpc": "no step over 1000 (issue 17)",
    "offline_rtf": ">= 15",
    "lockstep_rtf": ">= 2",
    "realtime.rate_hz": "1000 +- 0.1 %",
    "realtime.on_time_fraction": ">= 0.999",
    "realtime.latency_us": "p99 <= 1000",
    "realtime.lost_messages": "0",
    "realtime.controller_diagnostics": "OK in every sample",
    "memory.growth_kb": "<= 1024 per node",
    "cpu_per_step_us.realtime": "total <= 1000",
}


def _private_environment(domain_id: int) -> Path:
    """This process's own DDS settings (set before rclpy is imported anywhere)."""
    log_dir = Path(tempfile.mkdtemp(prefix="apc_bench_ros_log_"))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = str(domain_id)
    os.environ["ROS_LOG_DIR"] = str(log_dir)
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    os.environ.setdefault("MPLBACKEND", "Agg")
    return log_dir


def _fmt(x: Any, digits: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        if not math.isfinite(x):
            return "nan"
        return f"{x:.{digits}g}" if abs(x) < 1e4 else f"{x:.0f}"
    return str(x)


def _with_total(per_node: dict[str, float]) -> dict[str, float]:
    """CPU per 1 ms step of each node (user + system, every thread) [µs], and their total."""
    return {**per_node, "total": round(sum(per_node.values()), 1)}


def _verdict(ok: bool | None) -> str:
    return "-" if ok is None else ("pass" if ok else "MISS")


def realtime_block(
    result: Any, floor_us: Any, sim_diag: dict[str, str], on_time_floor: float | None = None
) -> dict:
    """The ``realtime`` object of bench.json: latency is the simulator's own whole-run figure
    (publish of state k -> arrival of its command in its loop), floor the ping-pong; the
    on-time fraction's floor is the machine's (`benchmarks.wakeup`)."""
    import numpy as np

    from benchmarks import system

    steps = int(sim_diag.get("steps", "0") or 0)
    late = int(sim_diag.get("commands_late", "0") or 0)
    lost = system.lost_messages(result)
    latency = system.sim_run_latency_us(result)
    floor_p50 = float(np.median(floor_us)) if len(floor_us) else math.nan
    p50 = latency["p50"]
    latency["floor_p50"] = round(floor_p50, 1) if math.isfinite(floor_p50) else None
    latency["ratio"] = round(p50 / floor_p50, 3) if p50 and math.isfinite(floor_p50) else None
    return {
        "rate_hz": round(system.step_rate(result), 3),
        "on_time_fraction": round(1.0 - late / steps, 6) if steps else None,
        "on_time_floor": on_time_floor,
        "latency_us": latency,
        "lost_messages": int(sum(max(0, v) for v in lost.values())),
        "controller_diagnostics": system.controller_diagnostics(result),
    }


def lockstep_rtfs(result: Any, duration: float) -> list[float]:
    """Real-time factor of each 1 s of sim time (1000 steps) up to ``duration``."""
    from benchmarks import system

    table = result.stamps["/joint_states"]
    out = []
    step = 1000
    last = int(round(duration * 1000))
    for k0 in range(1, last - step + 1, step):
        a, b = table.get(k0 * system.DT_NS), table.get((k0 + step) * system.DT_NS)
        if a and b and b[0] > a[0]:
            out.append(step * system.DT_NS / (b[0] - a[0]))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="benchmarks.run", description=__doc__.split("\n\n")[0])
    parser.add_argument("--output", type=Path, default=Path("runs/bench"))
    parser.add_argument("--quick", action="store_true", help="short runs (5 s realtime)")
    parser.add_argument("--domain-id", type=int, default=DEFAULT_DOMAIN_ID,
                        help="first of the 3 ROS domains used (1..99)")  # fmt: skip
    parser.add_argument("--keep-bags", action="store_true", help="keep the runs' bags and logs")
    parser.add_argument("--only", help="comma-separated subset: step,mpc,offline,lockstep,"
                        "realtime,growth,sweep (development)")  # fmt: skip
    args = parser.parse_args(argv)
    if not 1 <= args.domain_id <= 99:
        parser.error(f"--domain-id={args.domain_id} must be in 1..99 (3 domains are used)")
    ros_log = _private_environment(args.domain_id)
    only = set(args.only.split(",")) if args.only else None

    import numpy as np

    from benchmarks import core, system, wakeup
    from benchmarks.machine import describe, machine_info
    from benchmarks.pingpong import round_trips_us
    from benchmarks.stats import rate, timing
    from msg_tools.realtime import loop_cores

    def wanted(name: str) -> bool:
        return only is None or name in only

    def say(text: str) -> None:
        print(f"[bench] {text}", flush=True)

    info = machine_info()
    say(describe(info))
    t_start = time.monotonic()
    doc: dict[str, Any] = {"schema": "apc_bench/1", "quick": args.quick,
                           "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                           "machine": info, "targets": TARGETS}  # fmt: skip
    details: dict[str, Any] = {}
    work = system.make_work_dir()
    realtime_s = 5.0 if args.quick else 60.0
    memory_at = (2.0, 5.0) if args.quick else (10.0, 60.0)
    try:
        if wanted("step"):
            say("controller_step_us ...")
            doc["controller_step_us"], details["controller_step_us"] = core.controller_step(
                args.quick)
        if wanted("mpc") and _has_mpc():
            say("controller_step_us with the balance MPC (one push, in the closed loop) ...")
            doc["controller_step_us_mpc"] = core.mpc_step(args.quick)
        if wanted("offline"):
            say("offline_rtf ...")
            doc["offline_rtf"], details["offline_rtf"] = core.offline_rtf(args.quick)
        if wanted("lockstep"):
            say("lockstep_rtf (4 processes, paper scenario, 10 s of sim time) ...")
            result = system.run_system("lockstep", 10.0, args.domain_id, work)
            rtfs = lockstep_rtfs(result, 10.0)
            offline = doc.get("offline_rtf", {}).get("median")
            doc["lockstep_rtf"] = rate(rtfs, offline if offline else math.nan)
            details["lockstep_rtf"] = {
                "per_second": [round(x, 3) for x in rtfs],
                "overall": round(system.real_time_factor(result, 10.0), 3),
                "lost_messages": system.lost_messages(result),
                "commands_missed": result.sim_diag.get("commands_missed"),
                "latency_sim_windows": system.sim_window_latency(result),
                "cpu_us_per_step": system.cpu_us_per_step(result),
                "cpu_wakeup_latency_us": result.cpu_wakeup_latency_us,
                "cores": result.cores,
                "floor": "offline_rtf of this run",
            }
            doc.setdefault("cpu_per_step_us", {})["lockstep"] = _with_total(
                system.cpu_us_per_step(result))
        if wanted("realtime"):
            say("latency floor: JointState ping-pong between two processes ...")
            env = system.child_env(args.domain_id + 2, work / "pingpong" / "ros_log")
            floor_us = round_trips_us(env, args.domain_id + 2, work / "pingpong",
                                      500 if args.quick else 2000)  # fmt: skip
            cores = list(loop_cores() or (0,))
            slack = PERIOD_US - (float(np.median(floor_us)) if len(floor_us) else 0.0)
            say(f"wake-up floor: a 1 kHz loop doing nothing on cores {cores} ...")
            wake = wakeup.measure(cores, 5.0 if args.quick else 20.0, slack, env=env)
            say(f"realtime ({realtime_s:g} s at 1 kHz, 4 processes) ...")
            result = system.run_system("realtime", realtime_s, args.domain_id + 1, work,
                                       memory_at=memory_at)  # fmt: skip
            doc["realtime"] = realtime_block(result, floor_us, result.sim_diag,
                                             wake["on_time_floor"])  # fmt: skip
            details["realtime"] = {
                "steps": result.sim_diag.get("steps"),
                "commands_late": result.sim_diag.get("commands_late"),
                "commands_outdated": result.sim_diag.get("commands_outdated"),
                "overruns": result.sim_diag.get("overruns"),
                "lost_per_topic": system.lost_messages(result),
                "recorder_sequence_gaps": system.recorder_sequence_gaps(result.recorder_summary),
                "latency_sim_windows": system.sim_window_latency(result),
                "latency_definition": "the simulator's own measure: publish of state k -> "
                "arrival of the command stamped k in its loop, every step since start-up "
                "(10 us histogram); floor: JointState ping-pong round trip between two "
                "processes (the pinger waits with the simulator's wait set)",
                "publish_to_publish_us": timing(system.publish_latencies_us(result), floor_us),
                "cpu_us_per_step": system.cpu_us_per_step(result),
                "machine_us_per_step": system.machine_us_per_step(result),
                "late_and_steal": system.late_and_steal(result),
                "wakeup_floor": wake,
                "cpu_wakeup_latency_us": result.cpu_wakeup_latency_us,
                "cores": result.cores,
                "wall_s": round(result.wall_s, 2),
            }
            doc.setdefault("cpu_per_step_us", {})["realtime"] = _with_total(
                system.cpu_us_per_step(result))
            a, b = (f"{t:g}s" for t in memory_at)
            memory = {}
            for node, samples in result.memory.items():
                first, second = samples.get(a, {}), samples.get(b, {})
                memory[node] = {
                    "peak_rss_kb": samples.get("end", {}).get("peak_rss_kb"),
                    f"rss_{a}_kb": first.get("rss_kb"),
                    f"rss_{b}_kb": second.get("rss_kb"),
                    "growth_kb": (second.get("rss_kb", 0) - first.get("rss_kb", 0))
                    if first and second else None,
                }  # fmt: skip
            doc["memory"] = memory
        growth: dict[str, Any] = {}
        if wanted("growth"):
            say("growth with joints ...")
            growth["joints"] = core.growth_with_joints(args.quick)
        if wanted("sweep"):
            say("sweep throughput (1 and 2 workers) ...")
            growth["sweep"] = core.sweep_throughput(args.quick)
        if growth:
            doc["growth"] = growth
    finally:
        if args.keep_bags:
            say(f"bags and logs kept in {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
        shutil.rmtree(ros_log, ignore_errors=True)
    doc["details"] = details
    doc["machine"]["load_average_end"] = machine_info()["load_average"]
    doc["wall_time_s"] = round(time.monotonic() - t_start, 1)
    doc["verdicts"] = verdicts(doc)
    args.output.mkdir(parents=True, exist_ok=True)
    path = args.output / "bench.json"
    path.write_text(json.dumps(doc, indent=2) + "\n")
    print(table(doc))
    say(f"wrote {path} in {doc['wall_time_s']:.0f} s")
    return 0


def _has_mpc() -> bool:
    """crocoddyl and mim-solvers are installed (the ``optimal`` extra)."""
    import importlib.util

    return all(importlib.util.find_spec(m) is not None for m in ("crocoddyl", "mim_solvers"))


def verdicts(doc: dict[str, Any]) -> dict[str, bool]:
    """pass (True) / miss (False) per target, for what was measured."""
    out: dict[str, bool] = {}
    step = doc.get("controller_step_us")
    if step:
        out["controller_step_us"] = bool(step["p50"] <= 13.0 and step["p99"] <= 100.0)
    mpc = doc.get("controller_step_us_mpc")
    if mpc:
        out["controller_step_us_mpc"] = bool(mpc["steps_over_1ms"] == 0)
    if "offline_rtf" in doc:
        out["offline_rtf"] = bool((doc["offline_rtf"]["median"] or 0) >= 15.0)
    if "lockstep_rtf" in doc:
        out["lockstep_rtf"] = bool((doc["lockstep_rtf"]["median"] or 0) >= 2.0)
    rt = doc.get("realtime")
    if rt:
        out["realtime.rate_hz"] = bool(abs(rt["rate_hz"] - 1000.0) <= 1.0)
        out["realtime.on_time_fraction"] = bool((rt["on_time_fraction"] or 0) >= 0.999)
        out["realtime.latency_us"] = bool((rt["latency_us"]["p99"] or math.inf) <= 1000.0)
        out["realtime.lost_messages"] = rt["lost_messages"] == 0
        diag = rt.get("controller_diagnostics")
        if diag:
            out["realtime.controller_diagnostics"] = bool(
                diag["samples"] and diag["ok_samples"] == diag["samples"])
    cpu = doc.get("cpu_per_step_us", {}).get("realtime")
    if cpu:
        out["cpu_per_step_us.realtime"] = bool(cpu["total"] <= 1000.0)
    mem = doc.get("memory")
    if mem:
        out["memory.growth_kb"] = all(
            m["growth_kb"] is not None and m["growth_kb"] <= 1024 for m in mem.values()
        )
    sweep = doc.get("growth", {}).get("sweep", {})
    if "per_trial_slower_than_pool_2" in sweep:
        out["sweep.per_trial_slower_than_pool_2"] = bool(
            sweep["per_trial_slower_than_pool_2"] <= 0.05)
    if "speedup_2_workers" in sweep:
        out["sweep.speedup_2_workers"] = bool(sweep["speedup_2_workers"] >= 1.6)
    return out


def table(doc: dict[str, Any]) -> str:
    """The console table: value, floor, ratio, target, pass/miss."""
    v = doc.get("verdicts", {})
    rows: list[tuple[str, ...]] = [("measure", "value", "floor", "ratio", "target", "result")]
    step = doc.get("controller_step_us")
    if step:
        rows.append(("controller_step_us p50 / p99 / max",
                     f"{_fmt(step['p50'])} / {_fmt(step['p99'])} / {_fmt(step['max'])}",
                     _fmt(step["floor_p50"]), _fmt(step["ratio"]), TARGETS["controller_step_us"],
                     _verdict(v.get("controller_step_us"))))  # fmt: skip
    mpc = doc.get("controller_step_us_mpc")
    if mpc:
        rows.append(("controller_step_us balance mpc, one push: p50 / p99 / max",
                     f"{_fmt(mpc['p50'])} / {_fmt(mpc['p99'])} / {_fmt(mpc['max'])} "
                     f"({mpc['steps_over_1ms']} of {mpc['steps']} steps > 1 ms; "
                     f"{mpc['replans']} replans, mean {_fmt(mpc['replan_ms_mean'])} ms)",
                     _fmt(mpc["floor_p50"]), _fmt(mpc["ratio"]),
                     TARGETS["controller_step_us_mpc"],
                     _verdict(v.get("controller_step_us_mpc"))))  # fmt: skip
    for name in ("offline_rtf", "lockstep_rtf"):
        r = doc.get(name)
        if r:
            rows.append((f"{name} (median)", _fmt(r["median"]), _fmt(r["floor"]),
                         _fmt(r["ratio"]), TARGETS[name], _verdict(v.get(name))))  # fmt: skip
    rt = doc.get("realtime")
    if rt:
        lat = rt["latency_us"]
        rows += [
            ("realtime rate_hz", _fmt(rt["rate_hz"], 6), "1000", "-",
             TARGETS["realtime.rate_hz"], _verdict(v.get("realtime.rate_hz"))),
            ("realtime on_time_fraction", _fmt(rt["on_time_fraction"], 6),
             _fmt(rt.get("on_time_floor"), 6), "-",
             TARGETS["realtime.on_time_fraction"], _verdict(v.get("realtime.on_time_fraction"))),
            ("realtime latency_us p50 / p99 / max",
             f"{_fmt(lat['p50'])} / {_fmt(lat['p99'])} / {_fmt(lat['max'])}",
             _fmt(lat["floor_p50"]), _fmt(lat["ratio"]), TARGETS["realtime.latency_us"],
             _verdict(v.get("realtime.latency_us"))),
            ("realtime lost_messages", str(rt["lost_messages"]), "-", "-",
             TARGETS["realtime.lost_messages"], _verdict(v.get("realtime.lost_messages"))),
        ]  # fmt: skip
        diag = rt.get("controller_diagnostics")
        if diag:
            rows.append((
                "realtime controller /diagnostics OK samples (answer p50 / p99 max us)",
                f"{diag['ok_samples']}/{diag['samples']} ({_fmt(diag['answer_p50_us_median'])} "
                f"/ {_fmt(diag['answer_p99_us_max'])})", "-", "-",
                TARGETS["realtime.controller_diagnostics"],
                _verdict(v.get("realtime.controller_diagnostics"))))

    for mode, cpu in (doc.get("cpu_per_step_us") or {}).items():
        nodes = " / ".join(f"{k} {_fmt(x)}" for k, x in cpu.items() if k != "total")
        rows.append((f"cpu_per_step_us {mode} (total; {nodes})", _fmt(cpu["total"]), "-", "-",
                     TARGETS["cpu_per_step_us.realtime"] if mode == "realtime" else "-",
                     _verdict(v.get("cpu_per_step_us.realtime")) if mode == "realtime" else "-"))
    for node, m in (doc.get("memory") or {}).items():
        rows.append((f"memory {node} peak RSS kB / growth kB",
                     f"{_fmt(m['peak_rss_kb'])} / {_fmt(m['growth_kb'])}", "-", "-",
                     TARGETS["memory.growth_kb"], _verdict(
                         m["growth_kb"] is not None and m["growth_kb"] <= 1024)))  # fmt: skip
    growth = doc.get("growth", {})
    for g in growth.get("joints", []):
        s = g["controller_step_us"]
        rows.append((f"growth: step_us, {g['joints']} joints p50 / p99",
                     f"{_fmt(s['p50'])} / {_fmt(s['p99'])}", _fmt(s["floor_p50"]),
                     _fmt(s["ratio"]), "-", "-"))  # fmt: skip
    sw = growth.get("sweep")
    if sw:
        for w in (1, 2):
            r, pool = sw[f"workers_{w}"], sw[f"pool_{w}"]
            slower = sw[f"slower_than_pool_{w}"]
            rows.append((f"growth: sweep trials/s, {w} Dask worker(s) (floor: plain pool)",
                         _fmt(r["trials_per_s"]), _fmt(pool["trials_per_s"]),
                         f"{100 * slower:+.1f} % slower", "-", "-"))  # fmt: skip
            # The target is per trial: a run's start-up and close are apart (in the JSON).
            per_trial = sw.get(f"per_trial_slower_than_pool_{w}")
            if per_trial is not None:
                rows.append((f"growth: sweep per trial, {w} Dask worker(s), start-up and close "
                             "left out (floor: plain pool)",
                             _fmt(r["trials"] / r["run_s"]), _fmt(pool["trials"] / pool["run_s"]),
                             f"{100 * per_trial:+.1f} % slower",
                             "<= 5 % slower" if w == 2 else "-",
                             _verdict(per_trial <= 0.05) if w == 2 else "-"))  # fmt: skip
        rows.append(("growth: sweep speed-up, 2 Dask workers against 1",
                     _fmt(sw["speedup_2_workers"]), "-", "-", "speed-up >= 1.6",
                     _verdict(sw["speedup_2_workers"] >= 1.6)))  # fmt: skip
        rows.append(("growth: sweep engine overhead per trial [ms]",
                     _fmt(sw["engine_overhead_ms_per_trial"]), "-", "-", "-", "-"))  # fmt: skip
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(widths[i]) for i, c in enumerate(r)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    m = doc["machine"]
    lines.append("")
    lines.append(f"machine: {m['cpu']}, {m['cores']} cores, load average "
                 f"{m['load_average']} -> {m.get('load_average_end')}; Python {m['python']}, "
                 f"rclpy {m['rclpy']}, pinocchio {m['pinocchio']}, pybullet {m['pybullet']}"
                 + (" (--quick)" if doc.get("quick") else ""))  # fmt: skip
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
