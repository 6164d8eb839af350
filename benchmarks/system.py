"""Benchmarks over ROS 2 with the nodes as separate processes: lockstep, realtime, memory.

The nodes are started the way ``apc_bringup`` starts them (``python -m <module> --ros-args
--params-file config/paper_squat.yaml``), with the simulator paused, on a private domain with
localhost-only discovery and a temporary ``ROS_LOG_DIR``. A small monitor node (its own context)
waits for the graph, unpauses, watches the simulator's ``/diagnostics`` and pauses again.

What is measured comes from two places that do not load the loop:

- the recorder's bag (every message with its DDS source timestamp = publish time, and its
  reception time at the recorder's reader): the real-time factor, the step rate, the
  state-to-command latency (publish of state k by the simulator -> reception of the command
  stamped k, on the same host as the simulator's own reader), and messages lost (every step's
  stamp must be there on every per-step topic);
- the simulator's last ``/diagnostics``: steps taken and steps taken without their answer
  (``commands_late``), its own latency percentiles per 1 s window.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import shutil
import struct
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from apc_controller.bringup import (
    Child,
    child_env,
    node_commands,
    pose_every,
    start_child,
    stop_children,
)
from apc_controller.report.coverage import ON_CHANGE_TOPICS, explained_every
from msg_tools.diagnostics import SIM_STATUS
from msg_tools.paths import share_file
from msg_tools.realtime import wakeup_latency_in_force
from msg_tools.watcher import Watcher

DT_NS = 1_000_000

#: Per-step topics with a header stamp (or the Clock's time), by publisher (the paper
#: scenario's controller reads /foot/wrench: its sim does not publish /foot/ankle_wrench).
SIM_TOPICS = ("/joint_states", "/foot/wrench", "/sim/foot_pose")
CONTROLLER_TOPICS = ("/joint_commands", "/apc/zmp", "/apc/zmp_model", "/apc/reference")
UNSTAMPED_PER_STEP = ("/apc/active",)
_STAMP = struct.Struct("<iI")


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far [s] (its threads included)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


#: The columns of /proc/stat's ``cpu`` line (every core summed), in order [clock ticks].
_PROC_STAT = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")


def machine_cpu_seconds() -> dict[str, float]:
    """CPU time of the whole machine so far by kind, every core summed [s]: ``steal`` is what
    the hypervisor ran elsewhere while this VM wanted the core (a 1 kHz loop's step is late
    then, whatever its code)."""
    try:
        with open("/proc/stat") as f:
            values = f.readline().split()[1:1 + len(_PROC_STAT)]
        tick = os.sysconf("SC_CLK_TCK")
        return {k: int(v) / tick for k, v in zip(_PROC_STAT, values, strict=True)}
    except (OSError, ValueError):
        return {}


def memory_kb(pid: int) -> dict[str, int]:
    """VmRSS and VmHWM (peak RSS) of a process [kB], from /proc."""
    out = {}
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(("VmRSS:", "VmHWM:")):
                    key, value = line.split(":", 1)
                    out[key] = int(value.split()[0])
    except OSError:
        pass
    return {"rss_kb": out.get("VmRSS", 0), "peak_rss_kb": out.get("VmHWM", 0)}


def cores_of(pid: int) -> str:
    """The cores every thread of a process may run on, as the kernel lists them (``0-1``,
    ``1``), their distinct values joined by ``;`` ("" once it has gone)."""
    lists = set()
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with contextlib.suppress(OSError), open(f"/proc/{pid}/task/{tid}/status") as f:
                lists.update(line.split()[1] for line in f if line.startswith("Cpus_allowed_list"))
    except OSError:
        pass
    return ";".join(sorted(lists))


class Monitor(Watcher):
    """The benchmark's own node: graph check, pause service, the simulator's diagnostics."""

    def __init__(self, domain_id: int) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from std_srvs.srv import SetBool

        super().__init__("bench_monitor", domain_id)
        self.sim_diag: list[tuple[float, dict[str, str]]] = []
        self.steal_s: list[float] = []  # the machine's steal time at each sim_diag sample [s]
        #: the controller's statuses while the sim ran: (level, message, values)
        self.controller_diag: list[tuple[int, str, dict[str, str]]] = []
        self.paused = False  # the run is over (a paused sim is a silent one: not counted)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        self._pause = self.node.create_client(SetBool, "/sim/set_pause")
        self._set_bool = SetBool

    def _on_diag(self, msg: Any) -> None:
        for status in msg.status:
            if status.name == SIM_STATUS:
                values = {kv.key: kv.value for kv in status.values}
                self.sim_diag.append((time.monotonic(), values))
                self.steal_s.append(machine_cpu_seconds().get("steal", math.nan))
            elif status.name == "apc_controller" and not self.paused:
                values = {kv.key: kv.value for kv in status.values}
                self.controller_diag.append((int.from_bytes(status.level, "little")
                                             if isinstance(status.level, bytes)
                                             else int(status.level), status.message, values))

    def last_sim(self) -> dict[str, str]:
        return self.sim_diag[-1][1] if self.sim_diag else {}

    def sim_time(self) -> float:
        return float(self.last_sim().get("sim_time [s]", 0.0))

    def graph_ready(self) -> bool:
        names = set(self.node.get_node_names())
        return (
            {"sim", "apc_controller", "disturbance", "recorder"} <= names
            and self._pause.service_is_ready()
            and self.node.count_subscribers("/joint_states") >= 2
            and self.node.count_subscribers("/apc/active") >= 1
            and self.node.count_subscribers("/sim/applied_wrench") >= 1
            and self.node.count_publishers("/joint_commands") >= 1
        )

    def set_pause(self, paused: bool, timeout: float = 5.0) -> bool:
        self.paused = paused
        response = self.call_client(self._pause, self._set_bool.Request(data=paused), timeout)
        return bool(response is not None and response.success)


@dataclass
class RunResult:
    """What one ROS run leaves: the bag's per-topic stamps, the last simulator diagnostics,
    memory samples, the recorder's summary."""

    mode: str
    wall_s: float
    bag_dir: Path
    sim_diag: dict[str, str]
    sim_windows: list[dict[str, str]]
    steal_at_windows: list[float] = field(default_factory=list)
    controller_diag: list[tuple[int, str, dict[str, str]]] = field(default_factory=list)
    memory: dict[str, dict[str, Any]] = field(default_factory=dict)
    cpu_s: dict[str, float] = field(default_factory=dict)
    machine_cpu_s: dict[str, float] = field(default_factory=dict)
    recorder_summary: str = ""
    stamps: dict[str, dict[int, tuple[int, int]]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    pose_every: int = 1  #: steps between two /sim/foot_pose (the run's ``foot_pose_rate``)
    #: The CPU wake-up latency in force while the nodes ran [µs] (`wakeup_latency_in_force`).
    cpu_wakeup_latency_us: int | None = None
    #: The cores each node's threads could run on once it ran (`cores_of`).
    cores: dict[str, str] = field(default_factory=dict)
    pids: dict[str, int] = field(default_factory=dict)  #: process id of each node


def read_bag(bag_dir: Path) -> tuple[dict[str, dict[int, tuple[int, int]]], dict[str, int]]:
    """Per stamped topic ``{stamp_ns: (publish_ns, receive_ns)}`` (first copy of each stamp), and
    the message count of every topic, straight from the MCAP records (no deserialization)."""
    from mcap.reader import make_reader

    stamped = set(SIM_TOPICS + ON_CHANGE_TOPICS + CONTROLLER_TOPICS)
    stamps: dict[str, dict[int, tuple[int, int]]] = {t: {} for t in stamped}
    counts: dict[str, int] = {}
    for path in sorted(bag_dir.glob("*.mcap")):
        with open(path, "rb") as f:
            for _schema, channel, message in make_reader(f).iter_messages():
                topic = channel.topic
                counts[topic] = counts.get(topic, 0) + 1
                if topic in stamped:
                    sec, nsec = _STAMP.unpack_from(message.data, 4)
                    table = stamps[topic]
                    key = sec * 1_000_000_000 + nsec
                    if key not in table:
                        table[key] = (message.publish_time, message.log_time)
    return stamps, counts


def run_system(
    mode: str,
    duration: float,
    domain_id: int,
    work_dir: Path,
    memory_at: tuple[float, ...] = (),
    startup_timeout: float = 60.0,
    on_start: Callable[[dict[str, int]], None] | None = None,
) -> RunResult:
    """Start sim (``mode``), disturbance, recorder and controller on the paper scenario, run
    ``duration`` [s] (lockstep: of sim time; realtime: of wall time), stop, read the bag.

    Args:
        memory_at: wall times [s] after the unpause at which each node's memory is sampled.
        on_start: called with each node's process id right after the unpause (a tracer).

    Raises:
        RuntimeError: a node died or the graph did not come up.
    """
    scenario = str(share_file("config/paper_squat.yaml"))
    run_dir = work_dir / mode
    if run_dir.exists():
        shutil.rmtree(run_dir)
    log_dir = run_dir / "logs"
    log_dir.mkdir(parents=True)
    bag_dir = run_dir / "bag"
    env = child_env(domain_id, run_dir / "ros_log")
    commands = node_commands(Path(scenario), None, bag_dir, sim_mode=mode)
    children: dict[str, Child] = {}
    monitor = Monitor(domain_id)
    memory: dict[str, dict[str, Any]] = {}
    try:
        for name, cmd in commands.items():
            children[name] = start_child(name, cmd, env, log_dir)
        deadline = time.monotonic() + startup_timeout
        while not monitor.graph_ready():
            _check(children)
            if time.monotonic() > deadline:
                raise RuntimeError(f"{mode}: nodes not connected within {startup_timeout:.0f} s")
            monitor.spin(0.1)
        monitor.spin(1.0)  # the disturbance node's schedule reaches the sim
        if not monitor.set_pause(False):
            raise RuntimeError(f"{mode}: /sim/set_pause did not unpause the simulator")
        if on_start is not None:
            on_start({name: child.proc.pid for name, child in children.items()})
        start = time.monotonic()
        wakeup_latency = wakeup_latency_in_force()
        cores = {name: cores_of(child.proc.pid) for name, child in children.items()}
        cpu0 = {name: cpu_seconds(child.proc.pid) for name, child in children.items()}
        machine0 = machine_cpu_seconds()
        pending = sorted(memory_at)
        while True:
            _check(children)
            elapsed = time.monotonic() - start
            while pending and elapsed >= pending[0]:
                label = f"{pending.pop(0):g}s"
                for name, child in children.items():
                    memory.setdefault(name, {})[label] = memory_kb(child.proc.pid)
            if mode == "lockstep" and monitor.sim_time() >= duration:
                break
            if mode == "realtime" and elapsed >= duration and not pending:
                break
            if elapsed > 20.0 * duration + 60.0:
                raise RuntimeError(f"{mode}: sim time {monitor.sim_time()} s after {elapsed:.0f} s")
            monitor.spin(0.02)
        wall = time.monotonic() - start
        cpu = {name: cpu_seconds(c.proc.pid) - cpu0[name] for name, c in children.items()}
        machine = {k: v - machine0[k] for k, v in machine_cpu_seconds().items() if k in machine0}
        monitor.set_pause(True)
        seen = len(monitor.sim_diag)
        monitor.spin(1.2)
        while len(monitor.sim_diag) <= seen and time.monotonic() - start < wall + 5.0:
            monitor.spin(0.1)  # one diagnostics message after the pause: the final counters
        for name, child in children.items():
            memory.setdefault(name, {})["end"] = memory_kb(child.proc.pid)
    finally:
        stop_children(children, timeout=10.0)
        monitor.close()
    sim_windows = [v for _, v in monitor.sim_diag]
    stamps, counts = read_bag(bag_dir)
    return RunResult(
        mode=mode,
        pose_every=pose_every(Path(scenario), mode, DT_NS * 1e-9),
        wall_s=wall,
        bag_dir=bag_dir,
        sim_diag=monitor.last_sim(),
        sim_windows=sim_windows,
        steal_at_windows=list(monitor.steal_s),
        controller_diag=list(monitor.controller_diag),
        memory=memory,
        cpu_s=cpu,
        machine_cpu_s=machine,
        recorder_summary=children["recorder"].output(),
        stamps=stamps,
        counts=counts,
        cpu_wakeup_latency_us=wakeup_latency,
        cores=cores,
        pids={name: child.proc.pid for name, child in children.items()},
    )


def controller_diagnostics(result: RunResult) -> dict[str, Any]:
    """The controller's /diagnostics over a run, as a user watching them sees it: samples and
    how many were OK, the warnings given, the worst step (compute) p99 and the answer (state
    taken -> command published) p50 and p99 of its 1 s windows [µs]."""
    samples = [(level, message, values) for level, message, values in result.controller_diag
               if int(values.get("steps_last_period", "0") or 0) > 0]  # windows that stepped
    def worst(key: str) -> float | None:
        got = [float(v[key]) for _, _, v in samples if key in v]
        return round(max(got), 1) if got else None
    answers = sorted(float(v["answer_p50_us"]) for _, _, v in samples if "answer_p50_us" in v)
    return {
        "samples": len(samples),
        "ok_samples": sum(1 for level, _, _ in samples if level == 0),
        "warnings": sorted({message for level, message, _ in samples if level != 0}),
        "step_p99_us_max": worst("step_p99_us"),
        "answer_p50_us_median": round(answers[len(answers) // 2], 1) if answers else None,
        "answer_p99_us_max": worst("answer_p99_us"),
    }


def _check(children: dict[str, Child]) -> None:
    for child in children.values():
        if not child.alive():
            tail = "\n".join(child.output().splitlines()[-15:])
            raise RuntimeError(f"node '{child.name}' died (code {child.proc.returncode}):\n{tail}")


# -- analysis ---------------------------------------------------------------------------------


def _first_step_stamps(table: dict[int, tuple[int, int]], lo: int, hi: int) -> np.ndarray:
    keys = np.array(sorted(k for k in table if lo <= k <= hi), dtype=np.int64)
    return keys


def real_time_factor(result: RunResult, until_s: float) -> float:
    """Sim time / wall time from step 1 to the step at ``until_s``, on the simulator's own
    publish times of ``/joint_states``."""
    table = result.stamps["/joint_states"]
    keys = _first_step_stamps(table, DT_NS, int(round(until_s * 1e9)))
    if len(keys) < 2:
        return float("nan")
    (p0, _), (p1, _) = table[int(keys[0])], table[int(keys[-1])]
    return (keys[-1] - keys[0]) / max(p1 - p0, 1)


def step_rate(result: RunResult) -> float:
    """Steps per second of wall time over the run (simulator publish times), counted by the
    step index of the first and last recorded states, so that states the recorder lost in
    between do not lower it."""
    table = result.stamps["/joint_states"]
    keys = _first_step_stamps(table, DT_NS, 1 << 62)
    if len(keys) < 2:
        return float("nan")
    (p0, _), (p1, _) = table[int(keys[0])], table[int(keys[-1])]
    return round((int(keys[-1]) - int(keys[0])) / DT_NS) / ((p1 - p0) * 1e-9)


def publish_latencies_us(result: RunResult) -> np.ndarray:
    """Publish of state k (simulator) -> publish of the command stamped k (controller) [µs],
    from the DDS source timestamps in the bag, every answered step k >= 1."""
    states = result.stamps["/joint_states"]
    commands = result.stamps["/joint_commands"]
    keys = [k for k in states if k >= DT_NS and k in commands]
    return np.array([(commands[k][0] - states[k][0]) * 1e-3 for k in sorted(keys)])


def sim_run_latency_us(result: RunResult) -> dict[str, float | None]:
    """The simulator's whole-run latency (publish of state k -> arrival of its command in the
    simulator's loop): p50, p99 (10 µs histogram, upper bin edge) and max [µs]."""
    out: dict[str, float | None] = {}
    for key in ("p50", "p99", "max"):
        try:
            value = float(result.sim_diag[f"latency_run_{key} [ms]"]) * 1e3
        except (KeyError, ValueError):
            value = float("nan")
        out[key] = round(value, 1) if np.isfinite(value) else None
    return out


def lost_messages(result: RunResult) -> dict[str, int]:
    """Per-step messages published but missing from the bag, per topic.

    The simulator publishes every state 0..K (K = its step count) on each of its per-step
    topics (``/sim/foot_pose`` on every ``pose_every``-th of them), and the push on change (as
    many stamps as its ``applied_wrench_messages``). The controller publishes a command for
    each state it answers, and what explains it for the first state it answers in each
    ``explain_period`` (every state, or once per N steps:
    `apc_controller.report.coverage.explained_every`): a state answered on any of its
    topics must be on the command topic, and the first answered state of each period on every
    explanation topic (a state the controller never answered is not the recorder's loss).
    """
    steps = int(result.sim_diag.get("steps", "-1"))
    if steps < 0:
        steps = max(result.stamps["/joint_states"], default=0) // DT_NS
    hi = steps * DT_NS
    lost = {}
    for topic in SIM_TOPICS:
        every = result.pose_every if topic == "/sim/foot_pose" else 1
        have = sum(1 for k in result.stamps[topic] if 0 <= k <= hi and k // DT_NS % every == 0)
        lost[topic] = steps // every + 1 - have
    sent = int(result.sim_diag.get("applied_wrench_messages", "-1"))
    for topic in ON_CHANGE_TOPICS:
        have = sum(1 for k in result.stamps[topic] if 0 <= k <= hi)
        lost[topic] = sent - have if sent >= 0 else 1 - min(have, 1)  # else: at least state 0's
    held = {t: {k for k in result.stamps[t] if 0 <= k <= hi} for t in CONTROLLER_TOPICS}
    answered = set().union(*held.values())
    lost["/joint_commands"] = len(answered - held["/joint_commands"])
    explained = [t for t in CONTROLLER_TOPICS if t != "/joint_commands"]
    every = max(explained_every(np.array(sorted(held[t])) // DT_NS) for t in explained)
    first_of_period: dict[int, int] = {}
    for k in sorted(answered):
        first_of_period.setdefault(k // DT_NS // every, k)
    expected = set(first_of_period.values())
    for topic in explained:
        lost[topic] = len(expected - held[topic])
    for topic in UNSTAMPED_PER_STEP:
        lost[topic] = max(0, len(expected) - result.counts.get(topic, 0))
    return lost


def recorder_sequence_gaps(summary: str) -> int:
    """The recorder's own count of publisher sequence gaps (0 if it reports none)."""
    match = re.search(r"\((\d+) messages missing upstream", summary)
    return int(match.group(1)) if match else 0


def sim_window_latency(result: RunResult) -> dict[str, float | None]:
    """The simulator's own latency figures: median of the 1 s windows' p50, max of their p99."""
    p50s, p99s = [], []
    for values in result.sim_windows:
        if values.get("state") != "running":
            continue
        try:
            a, b = float(values["latency_p50 [ms]"]), float(values["latency_p99 [ms]"])
        except (KeyError, ValueError):
            continue
        if np.isfinite(a) and np.isfinite(b):
            p50s.append(a * 1e3)
            p99s.append(b * 1e3)
    return {
        "p50_median_us": round(float(np.median(p50s)), 1) if p50s else None,
        "p99_max_us": round(float(np.max(p99s)), 1) if p99s else None,
        "windows": len(p50s),
    }


def sim_steps(result: RunResult) -> int:
    """Steps the simulator took in the run: its own count (states 0..K are K + 1 steps'
    states), else the states in the bag. Not the bag's count first: a recorder that loses
    states would inflate every per-step figure (seen: 7,100 of 34,332 states recorded)."""
    try:
        return int(result.sim_diag["steps"]) + 1
    except (KeyError, ValueError):
        return len(result.stamps["/joint_states"])


def cpu_us_per_step(result: RunResult) -> dict[str, float]:
    """CPU time each node spent per simulated step while running [µs] (load-independent)."""
    steps = sim_steps(result)
    return {name: round(cpu * 1e6 / max(steps, 1), 1) for name, cpu in result.cpu_s.items()}


def machine_us_per_step(result: RunResult) -> dict[str, float]:
    """The machine's CPU time per simulated step while the run ran, by kind [µs, every core
    summed]: ``busy`` (user + nice + system + irq + softirq), ``idle`` (+ iowait), ``steal``."""
    steps = sim_steps(result)
    m = result.machine_cpu_s
    if not m or not steps:
        return {}
    kinds = {"busy": ("user", "nice", "system", "irq", "softirq"), "idle": ("idle", "iowait"),
             "steal": ("steal",)}  # fmt: skip
    return {k: round(sum(m.get(c, 0.0) for c in cols) * 1e6 / steps, 1)
            for k, cols in kinds.items()}


def late_and_steal(result: RunResult) -> dict[str, Any]:
    """:func:`late_and_steal_windows` of a run's sim statuses."""
    return late_and_steal_windows(result.sim_windows, result.steal_at_windows)


def late_and_steal_windows(
    sim_windows: Sequence[dict[str, str]], steal_at_windows: Sequence[float]
) -> dict[str, Any]:
    """Per 1 s window of the sim's /diagnostics while it stepped: steps late and the machine's
    steal time [ms, every core summed], and how the late steps split between windows with and
    without steal (> 1 ms): does the host account for the lateness, or the loop?

    Args:
        sim_windows: the sim's status values, in order (``steps``, ``commands_late``).
        steal_at_windows: :func:`machine_cpu_seconds` ``steal`` [s] when each arrived.
    """
    rows = []
    samples = list(zip(sim_windows, steal_at_windows, strict=False))
    for (a, sa), (b, sb) in zip(samples, samples[1:], strict=False):
        try:
            steps = int(b["steps"]) - int(a["steps"])
            late = int(b["commands_late"]) - int(a["commands_late"])
        except (KeyError, ValueError):
            continue
        if steps > 0:
            rows.append((late, (sb - sa) * 1e3))
    if not rows:
        return {}
    late = np.array([r[0] for r in rows])
    steal = np.array([r[1] for r in rows])
    with_steal = steal > 1.0
    return {
        "windows": len(rows),
        "windows_with_steal": int(with_steal.sum()),
        "late_in_windows_with_steal": int(late[with_steal].sum()),
        "late_in_windows_without_steal": int(late[~with_steal].sum()),
        "steal_ms_per_window": {"p50": round(float(np.median(steal)), 2),
                                "max": round(float(steal.max()), 2)},
        "correlation": None if late.std() == 0 or steal.std() == 0
        else round(float(np.corrcoef(late, steal)[0, 1]), 3),
        # Bursts or a spread: the late steps of each window, and of the worst three windows.
        "late_per_window": [int(x) for x in late],
        "late_in_worst_3_windows": int(np.sort(late)[-3:].sum()),
    }


def make_work_dir() -> Path:
    return Path(tempfile.mkdtemp(prefix="apc_bench_"))
