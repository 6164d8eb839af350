"""Soak: the whole system in realtime mode for minutes, pushed at random every 2 s.

    python -m benchmarks.soak [--minutes 10] [--output runs/soak] [--push-period 2.0]
                              [--max-force 3.0] [--seed 0] [--domain-id 52]

Starts the simulator (``mode:=realtime``, the paper's parameters, ``/sim/foot_pose`` at the rate
``apc_bringup`` gives a realtime run), the controller (``apc``) and
the disturbance node as separate processes, as ``apc_bringup`` does, and pushes the robot every
``--push-period`` seconds of wall time through the disturbance node's ``push.*`` parameters and
``~/push`` service: a random horizontal direction, a magnitude uniform in [1 N, ``--max-force``]
for 0.125 s, on the trunk (point A) or on the waist 0.03 m above its origin (point B). The paper's
pushes are 2 N; ``apc`` survives these bounds when its loop keeps up.

A push is survived if the simulator does not report a fall (a ``/sim/fall`` message) by the
next push. After a fall the simulator is reset (``/sim/reset``: time back to 0, the controller
resets on the jump) and the soak goes on; falls are listed with the push that preceded them.

Reported in ``<output>/soak.json`` and printed: pushes sent / refused / survived / followed by a
fall; steps (simulator steps, steps taken without their answer = ``commands_late``, steps with
the timeout torque, outdated commands, resynchronisations) and the real-time factor; resident
memory (RSS) of each node at the start (after a 30 s warm-up), at the end, its peak and growth
(per minute, least squares over the samples after the warm-up; the samples every 10 s are in the
JSON); the /diagnostics statuses of each
node by level with their distinct messages (digits folded, counted); WARN/ERROR lines of each
node's log; and whether every process lived to the end.

Every process (this one included) runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` on the
``--domain-id`` domain with ``ROS_LOG_DIR`` under the output folder, whatever the caller's
environment says. Not part of ``make test``: ``make soak`` runs it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from apc_controller.bringup import NODE_MODULES, foot_pose_rate, loop_pinning
from benchmarks import wakeup
from benchmarks.system import late_and_steal_windows, machine_cpu_seconds
from msg_tools.diagnostics import (
    CONTROLLER_STATUS,
    DISTURBANCE_STATUS,
    SIM_STATUS,
)
from msg_tools.watcher import Watcher

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "config" / "paper_squat.yaml"
NODES = {name: NODE_MODULES[name] for name in ("sim", "controller", "disturbance")}
STATUS_NAMES = {SIM_STATUS: "sim", CONTROLLER_STATUS: "controller",
                DISTURBANCE_STATUS: "disturbance"}
LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}
WARM_UP_S = 30.0  # RSS growth is measured after this
RSS_PERIOD_S = 10.0
PUSH_DURATION = 0.125  # [s]
WAIST_OFFSET = (0.0, 0.0, 0.03)  # [m] the paper's point B
DEFAULT_DOMAIN_ID = 52
FLOOR_S = 20.0  # the machine's on-time floor (`benchmarks.wakeup`) before and after [s]


def private_environment(domain_id: int, log_dir: Path) -> dict[str, str]:
    """Set this process's DDS environment (before rclpy is imported) and return the children's."""
    log_dir.mkdir(parents=True, exist_ok=True)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = str(domain_id)
    os.environ["ROS_LOG_DIR"] = str(log_dir)
    os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env = os.environ.copy()
    env["PYTHONUNBUFFERED"] = "1"
    return env


def node_commands() -> dict[str, list[str]]:
    py = sys.executable
    params = ["--ros-args", "--params-file", str(SCENARIO)]
    # The sim as apc_bringup runs this scenario in realtime (its /sim/foot_pose rate).
    rate = foot_pose_rate(SCENARIO, "realtime")
    pose = [] if rate is None else ["-p", f"foot_pose_rate:={rate}"]
    pins = loop_pinning(SCENARIO)  # a core each, as apc_bringup gives them
    return {
        "sim": [py, "-m", NODES["sim"], *params, "-p", "mode:=realtime", *pose, *pins["sim"]],
        "controller": [py, "-m", NODES["controller"], *params, *pins["controller"]],
        # Not the scenario file: its timed schedule would add the paper's pushes.
        "disturbance": [py, "-m", NODES["disturbance"]],
    }


def rss_mb(pid: int) -> float:
    """Resident set size of a process [MB] (NaN once it has gone)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def fold(message: str) -> str:
    """A diagnostic or log message with its numbers folded, so that repeats count as one."""
    return re.sub(r"-?\d+(\.\d+)?", "#", message)


def random_push(rng: np.random.Generator, max_force: float) -> dict[str, Any]:
    link = "trunk" if rng.random() < 0.5 else "waist"
    angle = rng.uniform(0.0, 2.0 * math.pi)
    magnitude = rng.uniform(1.0, max_force)
    force = [round(magnitude * math.cos(angle), 6), round(magnitude * math.sin(angle), 6), 0.0]
    offset = list(WAIST_OFFSET) if link == "waist" else [0.0, 0.0, 0.0]
    return {"link": link, "force": force, "offset": offset, "duration": PUSH_DURATION,
            "magnitude": round(magnitude, 4)}


class SoakMonitor(Watcher):
    """The soak's own node: /sim/fall, /diagnostics (levels and figures for the summary), the
    disturbance node's parameters and services."""

    def __init__(self, domain_id: int) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rcl_interfaces.srv import SetParametersAtomically
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Header
        from std_srvs.srv import Trigger

        super().__init__("soak", domain_id)
        # The sim's falls, as it publishes them (/sim/fall: one message per fall, stamped).
        self.falls: list[float] = []  # [s] sim time of each fall, in arrival order
        self.node.create_subscription(
            Header, "/sim/fall", lambda m: self.falls.append(m.stamp.sec + m.stamp.nanosec * 1e-9),
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.last: dict[str, dict[str, str]] = {}  # node -> values of its last status
        self.levels: dict[str, Counter] = defaultdict(Counter)
        self.messages: dict[str, Counter] = defaultdict(Counter)
        self.series: dict[str, list[dict[str, str]]] = defaultdict(list)
        self.steal_s: list[float] = []  # the machine's steal time at each sim status [s]
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)
        self._trigger = Trigger
        self._set = SetParametersAtomically
        self.push_client = self.node.create_client(Trigger, "/disturbance/push")
        self.reset_client = self.node.create_client(Trigger, "/sim/reset")
        self.param_client = self.node.create_client(
            SetParametersAtomically, "/disturbance/set_parameters_atomically")

    def _on_diag(self, msg: Any) -> None:
        for status in msg.status:
            node = STATUS_NAMES.get(status.name)
            if node is None:
                continue
            level = status.level if isinstance(status.level, int) else status.level[0]
            values = {kv.key: kv.value for kv in status.values}
            values["_level"], values["_message"] = str(level), status.message
            self.last[node] = values
            self.series[node].append(values)
            if node == "sim":
                self.steal_s.append(machine_cpu_seconds().get("steal", math.nan))
            self.levels[node][LEVELS.get(level, str(level))] += 1
            if level > 0:
                self.messages[node][f"{LEVELS.get(level, level)}: {fold(status.message)}"] += 1

    def push(self, push: dict[str, Any]) -> tuple[bool, str]:
        """Set push.* atomically, then call ~/push; (success, message)."""
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue

        def doubles(values: list[float]) -> ParameterValue:
            return ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                                  double_array_value=[float(x) for x in values])

        params = [
            Parameter(name="push.link", value=ParameterValue(
                type=ParameterType.PARAMETER_STRING, string_value=push["link"])),
            Parameter(name="push.force", value=doubles(push["force"])),
            Parameter(name="push.offset", value=doubles(push["offset"])),
            Parameter(name="push.duration", value=ParameterValue(
                type=ParameterType.PARAMETER_DOUBLE, double_value=push["duration"])),
        ]
        result = self.call_client(self.param_client, self._set.Request(parameters=params))
        if result is None:
            return False, "no answer from set_parameters_atomically"
        if not result.result.successful:
            return False, f"parameters refused: {result.result.reason}"
        response = self.call_client(self.push_client, self._trigger.Request())
        if response is None:
            return False, "no answer from /disturbance/push"
        return bool(response.success), response.message

    def reset_sim(self) -> bool:
        response = self.call_client(self.reset_client, self._trigger.Request())
        return bool(response is not None and response.success)


def _start(name: str, cmd: list[str], env: dict[str, str], log_dir: Path) -> subprocess.Popen:
    log = open(log_dir / f"{name}.log", "wb")  # noqa: SIM115 - the child keeps it
    return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)


def _stop(children: dict[str, subprocess.Popen]) -> dict[str, int | None]:
    codes: dict[str, int | None] = {}
    for name in ("disturbance", "controller", "sim"):
        proc = children.get(name)
        if proc is None:
            continue
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10.0)
        codes[name] = proc.returncode
    return codes


def log_findings(path: Path) -> dict[str, Any]:
    """WARN/ERROR lines of a node's log: counts and the distinct (folded) messages."""
    warnings, errors = Counter(), Counter()
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        lines = []
    for line in lines:
        text = re.sub(r"\x1b\[[0-9;]*m", "", line)
        body = re.sub(r"^\[(\w+)\] \[[\d.]+\] \[[^\]]*\]: ", "", text)
        if "[WARN]" in text or "Warning" in text:
            warnings[fold(body)[:200]] += 1
        elif "[ERROR]" in text or "Error" in text or "Traceback" in text:
            errors[fold(body)[:200]] += 1
    return {"warnings": sum(warnings.values()), "errors": sum(errors.values()),
            "distinct_warnings": dict(warnings.most_common(10)),
            "distinct_errors": dict(errors.most_common(10))}


def rss_summary(samples: list[tuple[float, float]]) -> dict[str, float | None]:
    """Start (after the warm-up), end, peak and growth of RSS samples (t [s], MB)."""
    good = [(t, m) for t, m in samples if math.isfinite(m)]
    if not good:
        return {"start_mb": None, "end_mb": None, "peak_mb": None, "growth_mb": None,
                "growth_mb_per_min": None}
    after = [(t, m) for t, m in good if t >= WARM_UP_S] or good
    t = np.array([s[0] for s in after])
    m = np.array([s[1] for s in after])
    slope = float(np.polyfit(t, m, 1)[0]) * 60.0 if len(after) >= 3 and np.ptp(t) > 0 else 0.0
    return {"start_mb": round(float(m[0]), 2), "end_mb": round(float(m[-1]), 2),
            "peak_mb": round(max(x for _, x in good), 2),
            "growth_mb": round(float(m[-1] - m[0]), 2),
            "growth_mb_per_min": round(slope, 3)}


def _int(values: dict[str, str] | None, key: str) -> int | None:
    if not values or key not in values:
        return None
    try:
        return int(values[key])
    except ValueError:
        return None


def _floats(series: list[dict[str, str]], key: str) -> list[float]:
    out = []
    for values in series:
        try:
            x = float(values.get(key, "nan"))
        except ValueError:
            continue
        if math.isfinite(x):
            out.append(x)
    return out


def _fall(pushes: list[dict[str, Any]], epoch: int, fall_time: float,
          wall: float) -> dict[str, Any]:
    """Blame a fall (at sim time ``fall_time`` [s]) on the last push sent before it in this run
    (between resets); pushes sent after it hit a fallen robot and are not judged."""
    t_fall = fall_time
    blamed = None
    for p in pushes:
        if p["sent"] and p["epoch"] == epoch:
            if p["sim_start_s"] is not None and p["sim_start_s"] > t_fall:
                p["survived"] = None  # pushed after the fall
            else:
                blamed = p
    if blamed is not None:
        blamed["survived"] = False
    summary = None if blamed is None else {k: blamed[k] for k in ("link", "force", "sim_start_s")}
    return {"wall_s": round(wall, 1), "sim_fall_time_s": fall_time, "after_push": summary}


def run(args: argparse.Namespace) -> dict[str, Any]:
    out = args.output
    log_dir = out / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    env = private_environment(args.domain_id, out / "ros_log")
    rng = np.random.default_rng(args.seed)
    cores = sorted({int(cmd[cmd.index("-p") + 1].removeprefix("cpu:="))
                    for cmd in loop_pinning(SCENARIO).values() if "-p" in cmd} or {0})
    print(f"[soak] the machine's on-time floor: a 1 kHz loop doing nothing on cores {cores}, "
          f"{FLOOR_S:g} s ...", flush=True)  # fmt: skip
    floors = {"before": wakeup.measure(cores, FLOOR_S, wakeup.DEFAULT_SLACK_US, env=env)}
    monitor = SoakMonitor(args.domain_id)
    children = {name: _start(name, cmd, env, log_dir) for name, cmd in node_commands().items()}
    rss: dict[str, list[tuple[float, float]]] = defaultdict(list)
    pushes: list[dict[str, Any]] = []
    falls: list[dict[str, Any]] = []
    died: dict[str, int] = {}
    stop = {"requested": False}

    def request_stop(signum: int, frame: Any) -> None:
        stop["requested"] = True

    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    t_start = time.monotonic()
    wall = 0.0
    epoch = 0  # runs between sim resets
    try:
        # Up: the simulator steps (it starts on the controller's first command).
        deadline = time.monotonic() + 120.0
        while _int(monitor.last.get("sim"), "steps") in (None, 0):
            if time.monotonic() > deadline or stop["requested"]:
                raise RuntimeError("the simulator did not start stepping within 120 s")
            monitor.spin(0.2)
        t0 = time.monotonic()
        end = t0 + args.minutes * 60.0
        next_push = t0 + args.push_period
        next_rss = t0
        handled = 0  # /sim/fall messages already handled
        print(f"[soak] running {args.minutes:g} min, push every {args.push_period:g} s "
              f"(<= {args.max_force:g} N), logs in {log_dir}", flush=True)
        while time.monotonic() < end and not stop["requested"]:
            now = time.monotonic()
            if now >= next_rss:
                for name, proc in children.items():
                    rss[name].append((now - t0, rss_mb(proc.pid)))
                next_rss = now + RSS_PERIOD_S
            for name, proc in children.items():
                if proc.poll() is not None and name not in died:
                    died[name] = proc.returncode
                    print(f"[soak] {name} died with code {proc.returncode}", flush=True)
            if died:
                break
            if len(monitor.falls) > handled:
                fall_time = monitor.falls[handled]
                handled = len(monitor.falls)
                falls.append(_fall(pushes, epoch, fall_time, now - t0))
                print(f"[soak] fall at sim time {fall_time:.3f} s after "
                      f"{falls[-1]['after_push']}; resetting the sim", flush=True)
                monitor.reset_sim()
                epoch += 1
                next_push = time.monotonic() + args.push_period
            if now >= next_push:
                push = random_push(rng, args.max_force)
                ok, message = monitor.push(push)
                start = re.search(r"from sim time ([\d.]+) s", message)
                pushes.append({**push, "wall_s": round(now - t0, 2), "sent": ok,
                               "message": message, "survived": True if ok else None,
                               "epoch": epoch,
                               "sim_start_s": float(start.group(1)) if start else None})
                next_push += args.push_period
                if len(pushes) % 30 == 0:
                    s = monitor.last.get("sim", {})
                    print(f"[soak] {now - t0:6.0f} s: {len(pushes)} pushes, {len(falls)} falls, "
                          f"sim steps {s.get('steps')}, late {s.get('commands_late')}, "
                          f"rtf {s.get('real_time_factor')}", flush=True)
            monitor.spin(0.05)
        wall = time.monotonic() - t0
        monitor.spin(1.5)  # the last statuses
        # The last push had until now to cause a fall.
        if len(monitor.falls) > handled:
            falls.append(_fall(pushes, epoch, monitor.falls[handled], wall))
        for name, proc in children.items():
            rss[name].append((time.monotonic() - t0, rss_mb(proc.pid)))
    finally:
        codes = _stop(children)
        for s, handler in previous.items():
            signal.signal(s, handler)
        last = dict(monitor.last)
        series = dict(monitor.series)
        steal = list(monitor.steal_s)
        levels = {k: dict(v) for k, v in monitor.levels.items()}
        messages = {k: dict(v.most_common(15)) for k, v in monitor.messages.items()}
        monitor.close()

    if not died and not stop["requested"]:
        try:
            floors["after"] = wakeup.measure(cores, FLOOR_S, wakeup.DEFAULT_SLACK_US, env=env)
        except KeyboardInterrupt:  # the soak's own results are kept; the floor after is not
            print("[soak] interrupted: no floor after the soak", flush=True)
    sent = [p for p in pushes if p["sent"]]
    sim_last, ctrl_last = last.get("sim"), last.get("controller")
    sim_steps, sim_late = _int(sim_last, "steps"), _int(sim_last, "commands_late")
    sim_series = series.get("sim", [])
    rtf = _floats(sim_series, "real_time_factor")
    rate = _floats(sim_series, "step_rate [Hz]")
    p99 = _floats(sim_series, "latency_p99 [ms]")
    return {
        "config": {"minutes": args.minutes, "push_period_s": args.push_period,
                   "force_n": [1.0, args.max_force], "push_duration_s": PUSH_DURATION,
                   "links": ["trunk", "waist (offset 0.03 m)"], "seed": args.seed,
                   "domain_id": args.domain_id, "scenario": str(SCENARIO),
                   "sim": "realtime, paper parameters (command_timeout 0.5 s, zero torque)",
                   "foot_pose_rate_hz": foot_pose_rate(SCENARIO, "realtime")},
        "wall_s": round(time.monotonic() - t_start, 1),
        "soak_s": round(wall, 1),
        "stopped_early": bool(stop["requested"] or died),
        "processes": {"died": died, "exit_codes": codes},
        "pushes": {"requested": len(pushes), "sent": len(sent),
                   "refused": len(pushes) - len(sent),
                   "survived": sum(1 for p in sent if p["survived"]),
                   "followed_by_fall": sum(1 for p in sent if p["survived"] is False),
                   "not_judged_robot_down": sum(1 for p in sent if p["survived"] is None),
                   "falls_without_a_push": sum(1 for f in falls if f["after_push"] is None),
                   "refusals": Counter(fold(p["message"]) for p in pushes if not p["sent"]),
                   "max_force_n": round(max((p["magnitude"] for p in sent), default=0.0), 3)},
        "falls": falls,
        "steps": {
            "sim_steps": sim_steps,
            "late": sim_late,
            "on_time_fraction": (round(1.0 - sim_late / sim_steps, 6)
                                 if sim_steps and sim_late is not None else None),
            # what the machine alone allows (`benchmarks.wakeup`), just before and after
            "on_time_floor": {k: v["on_time_floor"] for k, v in floors.items()},
            "wakeup_floor": floors,
            "timeout_steps": _int(sim_last, "timeout_steps"),
            "outdated_commands": _int(sim_last, "commands_outdated"),
            "missed_lockstep": _int(sim_last, "commands_missed"),
            "overruns": _int(sim_last, "overruns"),
            "commands_received": _int(sim_last, "commands_received"),
            "controller_steps_since_last_reset": _int(ctrl_last, "steps"),
            "controller_fallbacks_since_last_reset": _int(ctrl_last, "fallbacks"),
            "controller_rejected_states": _int(ctrl_last, "rejected_states"),
            "controller_out_of_order_states": _int(ctrl_last, "out_of_order_states"),
            "real_time_factor": {"min": min(rtf, default=None),
                                 "mean": round(float(np.mean(rtf)), 4) if rtf else None},
            "step_rate_hz_mean": round(float(np.mean(rate)), 1) if rate else None,
            "latency_p99_ms": {"median": round(float(np.median(p99)), 3) if p99 else None,
                               "max": max(p99, default=None)},
            # as in make bench: do the late steps follow the host's steal time?
            "late_and_steal": late_and_steal_windows(sim_series, steal),
        },
        "rss": {name: {**rss_summary(samples),
                       "samples_mb": [[round(t, 1), round(m, 2)] for t, m in samples]}
                for name, samples in rss.items()},
        "diagnostics": {name: {"levels": levels.get(name, {}),
                               "messages": messages.get(name, {})} for name in NODES},
        "logs": {name: log_findings(log_dir / f"{name}.log") for name in NODES},
    }


def summary(doc: dict[str, Any]) -> str:
    p, s = doc["pushes"], doc["steps"]
    lines = [
        f"soak: {doc['soak_s']} s realtime"
        + (" (stopped early)" if doc["stopped_early"] else "")
        + (f"; died: {doc['processes']['died']}" if doc["processes"]["died"] else
           "; every process ran to the end"),
        f"  pushes: {p['sent']} sent ({p['refused']} refused), {p['survived']} survived, "
        f"{p['followed_by_fall']} followed by a fall, {p['not_judged_robot_down']} hit a fallen "
        f"robot (max {p['max_force_n']} N); {p['falls_without_a_push']} falls without a push",
        f"  on time {s.get('on_time_fraction')}; the machine's floor (a 1 kHz loop doing "
        f"nothing on the loop cores, {FLOOR_S:g} s) {s.get('on_time_floor')}",
        f"  steps: {s['sim_steps']} sim steps, {s['late']} late (no answer in time), "
        f"{s['timeout_steps']} with the timeout torque, {s['outdated_commands']} outdated "
        f"commands, {s['overruns']} overruns; RTF mean {s['real_time_factor']['mean']} "
        f"min {s['real_time_factor']['min']}; latency p99 median {s['latency_p99_ms']['median']}"
        f" ms, max {s['latency_p99_ms']['max']} ms",
    ]
    ls = s.get("late_and_steal") or {}
    if ls:
        lines.append(
            f"  late steps and the host's steal: {ls['late_in_windows_with_steal']} late in the "
            f"{ls['windows_with_steal']} of {ls['windows']} 1 s windows with steal (> 1 ms), "
            f"{ls['late_in_windows_without_steal']} in the others; steal per window p50 "
            f"{ls['steal_ms_per_window']['p50']} ms, max {ls['steal_ms_per_window']['max']} ms; "
            f"correlation {ls['correlation']}; worst 3 windows {ls['late_in_worst_3_windows']}"
        )
    for name, r in doc["rss"].items():
        lines.append(f"  RSS {name}: {r['start_mb']} -> {r['end_mb']} MB (peak {r['peak_mb']}, "
                     f"growth {r['growth_mb']} MB, {r['growth_mb_per_min']} MB/min)")
    for name, d in doc["diagnostics"].items():
        top = "; ".join(f"{m} x{n}" for m, n in list(d["messages"].items())[:3])
        lines.append(f"  /diagnostics {name}: {d['levels']}" + (f" - {top}" if top else ""))
    for name, g in doc["logs"].items():
        lines.append(f"  log {name}: {g['warnings']} warnings, {g['errors']} errors")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.soak",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="soak length [min]")
    parser.add_argument("--output", type=Path, default=Path("runs/soak"), help="output folder")
    parser.add_argument("--push-period", type=float, default=2.0, help="[s] between pushes")
    parser.add_argument("--max-force", type=float, default=3.0, help="[N] largest push")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--domain-id", type=int, default=DEFAULT_DOMAIN_ID, help="1..101")
    args = parser.parse_args(argv)
    if not 1 <= args.domain_id <= 101:
        parser.error(f"--domain-id={args.domain_id} must be in 1..101")
    if not (args.minutes > 0 and args.push_period > 0 and 1.0 <= args.max_force <= 10.0):
        parser.error("--minutes and --push-period must be > 0, --max-force in [1, 10] N")
    args.output.mkdir(parents=True, exist_ok=True)
    try:
        doc = run(args)
    except KeyboardInterrupt:  # before the nodes started (after, SIGINT ends the soak itself)
        print("[soak] interrupted before the soak started: nothing measured", file=sys.stderr)
        return 130
    path = args.output / "soak.json"
    path.write_text(json.dumps(doc, indent=2, default=str) + "\n")
    print(summary(doc))
    print(f"[soak] wrote {path}")
    return 1 if doc["processes"]["died"] else 0


if __name__ == "__main__":
    sys.exit(main())
