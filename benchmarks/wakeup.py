"""The machine's wake-up floor: how late a 1 kHz loop that does nothing is woken.

The on-time figure of the realtime run (a command before the next step) has a floor that no
code of this package can go under: the machine itself. One probe process per loop core, started
here as the nodes are (every thread under SCHED_FIFO, pinned to that core, the CPU wake-up
latency request of the nodes' default held: `msg_tools.realtime.make_realtime`), sleeps to each
1 ms tick of the monotonic clock and records how late it woke [ns], the whole time (what
cyclictest measures). Both probes run at once, nothing else of the benchmark running.

A tick is *lost* when a probe on any of the cores woke later than ``slack_us``: the part of the
1 ms period that a loop computing nothing would have left after a state -> command round trip
(`run.py` passes 1000 µs minus the ping-pong floor's p50). The on-time floor is the fraction of
ticks not lost. On the machine of the README (a 2-core VM, kernel booted ``preempt=none``),
``perf sched`` put most lost ticks on a thread of the VM's own agent, a kernel thread or an idle
vCPU (the host) holding the core for 0.3-1.8 ms (README, "Performance").

``python -m benchmarks.wakeup --trace 20`` runs the probes on the loop cores for 20 s under
``perf sched record`` and names, for each lost tick, the thread that held the core between the
tick and the late wake-up (``idle``: the idle task, so the vCPU itself did not run: the host);
``--core N --duration S --output F.npy`` is one probe (what `measure` starts).
"""

from __future__ import annotations

import argparse
import bisect
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

#: The probe's period [ns] (the simulator's step).
PERIOD_NS = 1_000_000
#: Lateness thresholds reported per second of probe [µs].
THRESHOLDS_US = (250, 500, 1000)
#: A tick later than this is lost where no round trip was measured [µs]: 1 ms minus a
#: JointState round trip here (p50 190-270 µs, `benchmarks.pingpong`).
DEFAULT_SLACK_US = 750.0


def probe(duration_s: float, period_ns: int = PERIOD_NS) -> tuple[int, np.ndarray]:
    """Sleep to each tick for ``duration_s``: (first tick [ns, monotonic], lateness [ns] (N,))."""
    n = max(1, int(duration_s * 1e9 / period_ns))
    late = np.empty(n, dtype=np.int64)
    clock = time.monotonic_ns
    sleep = time.sleep
    first = (clock() // period_ns + 10) * period_ns  # on the grid: probes line up
    tick = first
    for k in range(n):
        wait = tick - clock()
        if wait > 0:
            sleep(wait * 1e-9)
        late[k] = clock() - tick
        tick += period_ns
    return first, late


def main(argv: Sequence[str] | None = None) -> int:
    from msg_tools.realtime import loop_cores, make_realtime

    parser = argparse.ArgumentParser(prog="python -m benchmarks.wakeup",
                                     description=__doc__.split("\n")[0])  # fmt: skip
    parser.add_argument("--trace", type=float, help="[s] probes on the loop cores under perf")
    parser.add_argument("--slack", type=float, default=DEFAULT_SLACK_US,
                        help="[µs] a tick later is lost")  # fmt: skip
    parser.add_argument("--core", type=int, help="one probe on this core (with --output)")
    parser.add_argument("--duration", type=float, default=20.0, help="[s]")
    parser.add_argument("--priority", type=int, default=50)
    parser.add_argument("--wakeup-latency", type=int, default=0, help="[µs], -1: none")
    parser.add_argument("--output", type=Path, help=".npy: first tick, lateness")
    args = parser.parse_args(argv)
    if args.trace is not None:
        return _trace(list(loop_cores() or (0,)), args.trace, args.slack)
    if args.core is None or args.output is None:
        parser.error("--trace SECONDS, or --core N with --output F.npy")
    refused = make_realtime(args.priority, args.core, args.wakeup_latency)
    if refused:
        print(f"[wakeup] {refused}", file=sys.stderr)
    try:
        first, late = probe(args.duration)
    except KeyboardInterrupt:  # Ctrl-C reaches the probes with the program that started them
        return 130
    np.save(args.output, np.concatenate(([first], late)))
    return 0


def lost_tick_holders(
    runs: dict[int, tuple[int, np.ndarray]], sched: Sequence[Any], slack_us: float,
    probes: frozenset[int] = frozenset(),
) -> list[dict[str, Any]]:  # fmt: skip
    """Each wake-up later than ``slack_us`` of the probes ``runs`` (core -> first tick [ns],
    lateness [ns]), with what ran on its core from the tick to the wake-up: ``holder`` (the
    thread that ran longest there; ``idle`` for the idle task or no trace at all: the vCPU did
    not run; ``probe`` for a probe's own thread ``probes``, still catching up on a stall before)
    and ``ran_us`` (every thread)."""
    by_cpu: dict[int, list[Any]] = {}
    for r in sched:
        by_cpu.setdefault(r.cpu, []).append(r)
    out = []
    for core, (first, late) in runs.items():
        cpu_runs = by_cpu.get(core, [])
        starts = [r.start for r in cpu_runs]
        for k in np.flatnonzero(late > slack_us * 1e3):
            tick = first + int(k) * PERIOD_NS
            woke = tick + int(late[k])
            ran: dict[str, float] = {}
            i = max(0, bisect.bisect_right(starts, tick) - 1)
            while i < len(cpu_runs) and cpu_runs[i].start < woke:
                r = cpu_runs[i]
                overlap = min(r.end, woke) - max(r.start, tick)
                if overlap > 0:
                    name = ("idle" if r.tid == 0 else "probe" if r.tid in probes
                            else re.sub(r"[-/:]\S*$", "", r.comm))  # fmt: skip
                    ran[name] = ran.get(name, 0.0) + overlap * 1e-3
                i += 1
            covered = sum(ran.values())
            ran["idle"] = ran.get("idle", 0.0) + max(0.0, late[k] * 1e-3 - covered)
            out.append({
                "core": core, "late_us": round(float(late[k]) * 1e-3, 1),
                "holder": max(ran, key=ran.__getitem__),
                "ran_us": {n: round(v, 1) for n, v in ran.items() if v >= 1.0},
            })  # fmt: skip
    return out


def _trace(cores: list[int], duration_s: float, slack_us: float) -> int:
    """The probes under ``perf sched record``: who held the core at each lost tick."""
    from benchmarks.sched_trace import parse_perf_script

    perf = shutil.which("perf")
    if perf is None:
        print("wakeup: perf not found (linux-perf / linux-tools)", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="apc_wakeup_trace_") as tmp:
        data = Path(tmp) / "perf.data"
        rec = subprocess.Popen([perf, "sched", "record", "-k", "CLOCK_MONOTONIC", "-a", "-o",
                                str(data), "--", "sleep", str(duration_s + 2.0)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
        time.sleep(1.0)
        pids: list[int] = []
        runs = _run_probes(cores, duration_s, 50, 0, None, Path(tmp), pids)
        _, err = rec.communicate(timeout=duration_s + 60.0)
        if rec.returncode != 0 or not data.exists():
            print(f"wakeup: perf sched record failed: {err.decode(errors='replace')[-300:]}",
                  file=sys.stderr)  # fmt: skip
            return 2
        script = subprocess.run([perf, "script", "--ns", "-i", str(data), "-F",
                                 "cpu,time,event,trace"],
                                capture_output=True, text=True, check=True).stdout  # fmt: skip
    sched, _ = parse_perf_script(script.splitlines())
    rows = lost_tick_holders(runs, sched, slack_us, frozenset(pids))
    holders: dict[str, list[float]] = {}
    for row in rows:
        holders.setdefault(row["holder"], []).append(row["late_us"])
    summary = lateness_summary(runs, slack_us, duration_s)
    summary["holders"] = {
        name: {"ticks": len(v), "late_p50_us": round(float(np.median(v)), 1),
               "late_max_us": max(v)}
        for name, v in sorted(holders.items(), key=lambda kv: -len(kv[1]))
    }  # fmt: skip
    print(json.dumps(summary, indent=2))
    return 0


def measure(
    cores: Sequence[int], duration_s: float, slack_us: float, priority: int = 50,
    wakeup_latency: int = 0, env: dict[str, str] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """One probe per core in ``cores`` for ``duration_s``, all at once; see the module docstring.

    Returns:
        ``per_core`` (p50 / p99 / p99.9 / max [µs] and wake-ups later than each of
        `THRESHOLDS_US` per second), ``ticks``, ``lost_ticks``, ``on_time_floor`` (fraction of
        the ticks covered by every probe in which none woke later than ``slack_us``),
        ``slack_us`` and ``duration_s``.
    """
    with tempfile.TemporaryDirectory(prefix="apc_wakeup_") as tmp:
        runs = _run_probes(cores, duration_s, priority, wakeup_latency, env, Path(tmp))
    return lateness_summary(runs, slack_us, duration_s)


def _run_probes(
    cores: Sequence[int], duration_s: float, priority: int, wakeup_latency: int,
    env: dict[str, str] | None, tmp: Path, pids: list[int] | None = None,
) -> dict[int, tuple[int, np.ndarray]]:  # fmt: skip
    """One probe process per core, all at once: core -> (first tick [ns], lateness [ns]);
    their process ids are appended to ``pids``."""
    procs = []
    for core in cores:
        out = tmp / f"core{core}.npy"
        cmd = [sys.executable, "-m", "benchmarks.wakeup", "--core", str(core),
               "--duration", str(duration_s), "--priority", str(priority),
               "--wakeup-latency", str(wakeup_latency), "--output", str(out)]  # fmt: skip
        procs.append((core, out, subprocess.Popen(cmd, env=env)))
        if pids is not None:
            pids.append(procs[-1][2].pid)
    runs = {}
    for core, out, proc in procs:
        try:
            proc.wait(timeout=duration_s + 60.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if proc.returncode == 0 and out.exists():
            data = np.load(out)
            runs[core] = (int(data[0]), data[1:])
        else:
            print(f"[wakeup] the probe on core {core} ended with {proc.returncode}: left out",
                  file=sys.stderr)  # fmt: skip
    return runs


def lateness_summary(
    runs: dict[int, tuple[int, np.ndarray]], slack_us: float, duration_s: float
) -> dict[str, Any]:
    """The figures of `measure` from each core's (first tick [ns], lateness [ns] (N,)); no
    run at all (every probe failed): no ticks, ``on_time_floor`` None."""
    per_core = {}
    for core, (_, late) in runs.items():
        us = late * 1e-3
        seconds = len(us) * PERIOD_NS * 1e-9
        p50, p99, p999 = np.percentile(us, [50, 99, 99.9])
        per_core[str(core)] = {
            "p50_us": round(float(p50), 1), "p99_us": round(float(p99), 1),
            "p99_9_us": round(float(p999), 1), "max_us": round(float(us.max()), 1),
            **{f"over_{t}us_per_s": round(float(np.sum(us > t)) / seconds, 2)
               for t in THRESHOLDS_US},
        }  # fmt: skip
    # The ticks every probe covered, on the common 1 ms grid of the monotonic clock.
    start = max((first for first, _ in runs.values()), default=0)
    end = min((first + len(late) * PERIOD_NS for first, late in runs.values()), default=0)
    ticks = max(0, (end - start) // PERIOD_NS)
    lost = np.zeros(ticks, dtype=bool)
    for first, late in runs.values():
        offset = (start - first) // PERIOD_NS
        lost |= late[offset:offset + ticks] > slack_us * 1e3
    n_lost = int(lost.sum())
    return {
        "per_core": per_core,
        "ticks": int(ticks),
        "lost_ticks": n_lost,
        "on_time_floor": round(1.0 - n_lost / ticks, 6) if ticks else None,
        "slack_us": round(float(slack_us), 1),
        "duration_s": duration_s,
    }


if __name__ == "__main__":
    sys.exit(main())
