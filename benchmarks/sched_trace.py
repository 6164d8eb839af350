"""Why a realtime step was late: the scheduler's trace of a run, set against its bag.

``python -m benchmarks.sched_trace`` runs the whole system in realtime (as ``make bench``
does) and records ``perf sched`` (every thread's switches and wake-ups, on every core) over
the middle of the run. For each state whose command was published after the next state (from
the DDS publish times in the bag), it looks at the controller between the two publishes and
names what held the answer up:

- ``receive waited, a core idle``: the controller's Fast DDS receive thread, woken when the
  state arrived, waited more than ``WAIT_US`` for a core while a core was idle: the core was
  halted and slow to wake (a VM's vCPU, a deep C-state; what ``cpu_wakeup_latency`` is for);
- ``receive waited, cores busy``: it waited that long with both cores running other threads;
- ``main waited, ...``: the same for the controller's main thread, woken by the receive thread;
- ``controller ran long``: the controller's main thread ran more than ``LONG_RUN_US`` at a
  stretch (its rclpy work, its executor turn, or the host taking the core from under it);
- ``next state early``: answered within 1 ms of its state, but the next state came sooner
  (the sim published this one late);
- ``other``: none of these.

Needs ``perf`` with the sched tracepoints (root, or ``perf_event_paranoid`` <= 1 and tracefs
mounted); without it, it says so and exits 2. The monotonic clock of perf and the real-time
clock of the DDS stamps are matched once at the start (their drift over a run is microseconds).
"""

from __future__ import annotations

import argparse
import bisect
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["Run", "attribute", "late_states", "parse_perf_script"]

#: A receive thread's wait for a core longer than this counts [µs].
WAIT_US = 200.0
#: A run of the controller's main thread longer than this counts [µs].
LONG_RUN_US = 700.0
#: An idle stretch of a core shorter than this is not "a core idle" [µs].
IDLE_MIN_US = 100.0

_SWITCH = re.compile(
    r"\[(\d+)\]\s+([\d.]+):\s+sched:sched_switch: prev_comm=(.*) prev_pid=(\d+) prev_prio=(\d+) "
    r"prev_state=\S+ ==> next_comm=(.*) next_pid=(\d+) next_prio=(\d+)")
_WAKING = re.compile(r"\[(\d+)\]\s+([\d.]+):\s+sched:sched_waking: comm=(.*) pid=(\d+) ")


@dataclass(frozen=True)
class Run:
    """One stretch of a thread on a core [ns, monotonic]; ``tid`` 0 is the idle task."""

    cpu: int
    start: int
    end: int
    tid: int
    comm: str


def parse_perf_script(lines: Any) -> tuple[list[Run], dict[int, list[int]]]:
    """``perf script --ns -F cpu,time,event,trace`` of a ``perf sched record``: the runs of
    every core (sorted by start) and the wake-up times of every thread [ns]."""
    runs: list[Run] = []
    wakes: dict[int, list[int]] = defaultdict(list)
    current: dict[int, tuple[int, int, str]] = {}  # cpu -> (start, tid, comm)
    for line in lines:
        m = _SWITCH.search(line)
        if m:
            cpu, t = int(m.group(1)), round(float(m.group(2)) * 1e9)
            prev = current.get(cpu)
            if prev is not None and prev[1] == int(m.group(4)):
                runs.append(Run(cpu, prev[0], t, prev[1], prev[2]))
            current[cpu] = (t, int(m.group(7)), m.group(6))
            continue
        m = _WAKING.search(line)
        if m:
            wakes[int(m.group(4))].append(round(float(m.group(2)) * 1e9))
    runs.sort(key=lambda r: r.start)
    for times in wakes.values():
        times.sort()
    return runs, dict(wakes)


def late_states(states: dict[int, tuple[int, int]], commands: dict[int, tuple[int, int]],
                ) -> list[tuple[int, int, int]]:
    """(state publish, next state publish, command publish) [ns, real time] of every state whose
    command was published after the next state (``{stamp: (publish, receive)}`` of the bag)."""
    keys = sorted(states)
    out = []
    for k, k_next in zip(keys, keys[1:], strict=False):
        command = commands.get(k)
        if command is not None and command[0] > states[k_next][0]:
            out.append((states[k][0], states[k_next][0], command[0]))
    return out


def _idle_overlap(runs: list[Run], starts: list[int], cpus: set[int], a: int, b: int) -> float:
    """The longest stretch [µs] within [a, b] during which some core of ``cpus`` ran its idle
    task (or nothing that was recorded)."""
    by_cpu: dict[int, list[Run]] = defaultdict(list)
    i = max(0, bisect.bisect_left(starts, a - 50_000_000))
    for r in runs[i:]:
        if r.start > b:
            break
        if r.end > a and r.tid != 0:
            by_cpu[r.cpu].append(r)
    best = 0.0
    for cpu in cpus:
        t = a
        for r in by_cpu.get(cpu, []):  # sorted by start, as ``runs``
            best = max(best, (min(r.start, b) - t) / 1e3)
            t = max(t, r.end)
        best = max(best, (b - t) / 1e3)
    return best


def _wait_for_core(runs: list[Run], starts: list[int], cpus: set[int], tid_runs: list[Run],
                   tid_starts: list[int], tid_wakes: list[int], after: int, before: int,
                   ) -> tuple[float, float]:
    """The first wake-up of a thread at or after ``after`` (and before ``before``): how long it
    waited for a core [µs] and the longest stretch a core was idle meanwhile [µs]."""
    j = bisect.bisect_left(tid_wakes, after)
    if j == len(tid_wakes) or tid_wakes[j] >= before:
        return 0.0, 0.0
    woke = tid_wakes[j]
    r = bisect.bisect_left(tid_starts, woke)
    if r == len(tid_runs) or tid_runs[r].start >= before:
        return 0.0, 0.0
    wait = (tid_runs[r].start - woke) / 1e3
    idle = _idle_overlap(runs, starts, cpus, woke, tid_runs[r].start) if wait > WAIT_US else 0.0
    return wait, idle


def attribute(late: list[tuple[int, int, int]], runs: list[Run], wakes: dict[int, list[int]],
              main_tid: int, receive_tid: int) -> list[dict[str, Any]]:
    """For each late state (times in the trace's clock), what held the controller up (see the
    module docstring): the cause, the receive and main threads' waits for a core and the main
    thread's longest run [µs]."""
    starts = [r.start for r in runs]
    cpus = {r.cpu for r in runs}
    threads = {}
    for tid in (receive_tid, main_tid):
        own = [r for r in runs if r.tid == tid]
        threads[tid] = (own, [r.start for r in own], wakes.get(tid, []))
    out = []
    for published, _next, answered in late:
        receive_wait, receive_idle = _wait_for_core(runs, starts, cpus, *threads[receive_tid],
                                                    published - 50_000, answered)
        own, own_starts, _ = threads[receive_tid]
        k = bisect.bisect_left(own_starts, published - 50_000)
        received = own[k].end if k < len(own) and own[k].start < answered else published
        main_wait, main_idle = _wait_for_core(runs, starts, cpus, *threads[main_tid],
                                              received - 20_000, answered)
        i = max(0, bisect.bisect_left(starts, published - 50_000_000))
        longest = 0.0
        for run in runs[i:]:
            if run.start > answered:
                break
            if run.tid == main_tid and run.end > published:
                longest = max(longest, (run.end - run.start) / 1e3)
        latency = (answered - published) / 1e3
        if receive_wait > WAIT_US:
            cause = "receive waited, a core idle" if receive_idle > IDLE_MIN_US else \
                "receive waited, cores busy"
        elif main_wait > WAIT_US:
            cause = "main waited, a core idle" if main_idle > IDLE_MIN_US else \
                "main waited, cores busy"
        elif longest > LONG_RUN_US:
            cause = "controller ran long"
        elif latency < 1000.0:
            cause = "next state early"
        else:
            cause = "other"
        out.append({"cause": cause, "latency_us": round(latency, 1),
                    "receive_wait_us": round(receive_wait, 1),
                    "main_wait_us": round(main_wait, 1),
                    "idle_core_us": round(max(receive_idle, main_idle), 1),
                    "main_longest_run_us": round(longest, 1)})
    return out


def _threads(pid: int) -> dict[int, str]:
    """tid -> name of every thread of process ``pid``."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            out[int(tid)] = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
        except OSError:
            pass
    return out


def main(argv: list[str] | None = None) -> int:
    from benchmarks.system import make_work_dir, run_system

    parser = argparse.ArgumentParser(prog="python -m benchmarks.sched_trace",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=20.0, help="realtime run [s]")
    parser.add_argument("--trace", type=float, default=8.0,
                        help="seconds traced, from 4 s after the start (perf data grows ~6 MB/s)")
    parser.add_argument("--domain-id", type=int, default=75)
    parser.add_argument("--output", type=Path, default=Path("runs/sched_trace"))
    args = parser.parse_args(argv)
    if args.trace + 4.0 > args.duration:
        parser.error(f"--trace {args.trace:g} s does not fit a --duration of {args.duration:g} s")
    perf = shutil.which("perf")
    if perf is None:
        print("sched_trace: perf not found (linux-perf / linux-tools)", file=sys.stderr)
        return 2
    args.output.mkdir(parents=True, exist_ok=True)
    data = args.output / "perf.data"
    offset = time.time_ns() - time.clock_gettime_ns(time.CLOCK_MONOTONIC)
    tracer: dict[str, Any] = {}

    def trace() -> None:
        time.sleep(4.0)  # past the start-up
        tracer["proc"] = subprocess.Popen(
            [perf, "sched", "record", "-k", "CLOCK_MONOTONIC", "-a", "-o", str(data), "--",
             "sleep", str(args.trace)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    def start(pids: dict[str, int]) -> None:
        tracer["pids"] = pids
        tracer["threads"] = _threads(pids["controller"])
        tracer["thread"] = threading.Thread(target=trace, daemon=True)
        tracer["thread"].start()

    work = make_work_dir()
    try:
        result = run_system("realtime", args.duration, args.domain_id, work, on_start=start)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    tracer["thread"].join()
    proc = tracer["proc"]
    _, err = proc.communicate(timeout=60)
    if proc.returncode != 0 or not data.exists():
        print(f"sched_trace: perf sched record failed: {err.decode(errors='replace')[-500:]}",
              file=sys.stderr)
        return 2
    script = subprocess.run([perf, "script", "--ns", "-i", str(data), "-F",
                             "cpu,time,event,trace"],
                            capture_output=True, text=True, check=True).stdout  # fmt: skip
    runs, wakes = parse_perf_script(script.splitlines())
    main_tid = tracer["pids"]["controller"]
    busy = Counter(r.tid for r in runs if r.tid in tracer["threads"])
    receive = [t for t, n in tracer["threads"].items()
               if n.startswith(("dds.shm.", "dds.udp.")) and not n.endswith("wdog")]
    if not receive:
        print(f"sched_trace: no Fast DDS receive thread in the controller: "
              f"{sorted(set(tracer['threads'].values()))}", file=sys.stderr)
        return 2
    receive_tid = max(receive, key=lambda t: busy.get(t, 0))  # the one the data comes through
    lo, hi = runs[0].start, runs[-1].end
    late = [(a - offset, b - offset, c - offset) for a, b, c in
            late_states(result.stamps["/joint_states"], result.stamps["/joint_commands"])]
    late = [x for x in late if lo + 5_000_000 < x[0] < hi - 5_000_000]
    rows = attribute(late, runs, wakes, main_tid, receive_tid)
    main_runs = sorted((r.end - r.start) / 1e3 for r in runs if r.tid == main_tid)
    summary = {
        "traced_s": round((hi - lo) / 1e9, 2),
        "late_states": len(rows),
        "causes": dict(Counter(r["cause"] for r in rows).most_common()),
        "controller_main_runs": {
            "count": len(main_runs),
            "p50_us": main_runs[len(main_runs) // 2] if main_runs else None,
            "p99_us": main_runs[int(len(main_runs) * 0.99)] if main_runs else None,
            "over_long_run": sum(x > LONG_RUN_US for x in main_runs)},
        "cpu_wakeup_latency_us": result.cpu_wakeup_latency_us,
        "thresholds_us": {"wait": WAIT_US, "long_run": LONG_RUN_US, "idle": IDLE_MIN_US},
        "late": rows,
    }
    (args.output / "sched_trace.json").write_text(json.dumps(summary, indent=2) + "\n")
    data.unlink(missing_ok=True)
    print(json.dumps({k: v for k, v in summary.items() if k != "late"}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
