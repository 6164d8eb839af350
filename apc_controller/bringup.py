"""apc_bringup: run a scenario end to end, the launch file this environment cannot run.

    apc_bringup SCENARIO.yaml [--duration S] [--output DIR] [--mode id|apc] [--compare] [--offline]
                [--sim-mode lockstep|realtime] [--overwrite]

Starts the simulator, disturbance node, recorder and controller as separate processes from one
scenario file (a ROS 2 parameters file with sections ``sim``, ``apc_controller``, ``disturbance``
and ``bringup``), waits until every node is up and the recorder listens, unpauses the simulator,
which pauses itself once the state of the given sim duration is published (``pause_at``: a run
of exactly duration / time_step steps), waits until the recorder has every step of every topic,
stops every process cleanly (recorder first, so the bag is complete), then writes the report.
The sim runs in lockstep unless the scenario's ``sim.mode`` or ``--sim-mode`` says realtime.
The sim and the controller are pinned to a core each (`loop_pinning`; a scenario that sets
``cpu`` for either keeps its own). If a node dies, it says which one, prints its last log lines,
stops the others and exits non-zero. ``--offline`` runs the same scenario in one process without
ROS. SIGINT/SIGTERM stop every child within seconds and still finalize the bag.

Every child runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` on the domain of ``--domain-id``
(default: ``ROS_DOMAIN_ID`` if set to 1..101, else 57).
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from apc_controller.child import PARENT_PID_ENV
from apc_controller.report.coverage import ANSWER_TOPICS, ON_CHANGE_TOPICS, run_topics
from apc_controller.scenario import Scenario, read_document, section
from apc_controller.status_line import MODES, StatusLine
from msg_tools.dds import use_package_profile
from msg_tools.errors import ApcError
from msg_tools.realtime import loop_cores
from msg_tools.recorder_counts import TOPIC as COUNTS_TOPIC
from msg_tools.recorder_counts import counts_from_json
from msg_tools.waiter import ClockReader
from msg_tools.watcher import Watcher
from sim_bridge.push import PushRejectedError, accepted_from_json
from sim_bridge.sim_settings import paused_stamp_ns, publish_every

# Start order matters: the recorder and the disturbance node must be listening before the first
# step; the controller last, since in lockstep its first answer would start the clock.
NODE_MODULES = {
    "sim": "sim_bridge.sim_node",
    "disturbance": "sim_bridge.disturbance_node",
    "recorder": "msg_tools.recorder",
    "controller": "apc_controller.controller_node",
}
STOP_ORDER = ("recorder", "controller", "disturbance", "sim")
DEFAULT_DOMAIN_ID = 57
STALL_TIMEOUT = 30.0  # [s] of wall time without sim-time progress before a run counts as stuck
#: How long [s] to wait at most for the recorder to catch up: at the end of a run, on a signal.
RECORDER_SETTLE_TIMEOUT = 30.0
RECORDER_SETTLE_ON_SIGNAL = 2.0
#: ... after a node died [s]. When a process is SIGKILLed, Fast DDS can stop delivering the
#: topics it shared to the other readers (seen here for the dead controller's inputs and output,
#: about 80 steps before its death, once in 25 loaded runs; upstream: eProsima/Fast-DDS#5469).
#: A live writer repairs that on its next periodic heartbeat, every 3 s by default: wait for
#: two of them. What the dead node wrote and nobody received is gone.
RECORDER_SETTLE_AFTER_DEATH = 7.0
RECORDER_REPORT_PERIOD = 0.25  # [s] of the recorder's /recorder/counts in a bringup run
#: Topics, besides the run's per-step ones, the recorder must report a message on before the
#: sim is unpaused (each one matches on its own; see Monitor.graph_ready).
RECORDED_BEFORE_START = ("/clock", "/robot_description", "/apc/support_polygon")

class BringupError(ApcError):
    """A node died or did not come up; the message says which and why."""


@dataclass
class Child:
    """One node process and its log file."""

    name: str
    proc: subprocess.Popen
    log_path: Path

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        return self.log_path.read_text(errors="replace")

    def tail(self, lines: int = 20) -> str:
        return "\n".join(self.output().splitlines()[-lines:])


@dataclass
class Stopper:
    """Turns SIGINT/SIGTERM into a flag the loops check, so children are stopped cleanly."""

    requested: bool = False
    previous: dict[int, Any] = field(default_factory=dict)

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self.previous[sig] = signal.signal(sig, self._handle)

    def restore(self) -> None:
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)

    def _handle(self, signum: int, frame: object) -> None:
        self.requested = True


def child_env(domain_id: int, log_dir: Path | None = None) -> dict[str, str]:
    """Environment of every child: localhost-only DDS on the chosen domain, whatever the caller
    set; ROS logs under ``log_dir`` if given; Python's fault handler on, so that a node that
    dies of a native fault (a segfault in the middleware) leaves its threads' Python stacks
    in its log."""
    env = os.environ.copy()
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain_id)
    if log_dir is not None:
        env["ROS_LOG_DIR"] = str(log_dir)
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("PYTHONFAULTHANDLER", "1")
    use_package_profile(env)
    return env


def exit_codes_text(codes: dict[str, int]) -> str:
    """``sim: 1, disturbance: -11 (SIGSEGV)``: each process's exit code, a signal named."""
    def one(code: int) -> str:
        if code < 0:
            try:
                return f"{code} ({signal.Signals(-code).name})"
            except ValueError:
                pass
        return str(code)

    return ", ".join(f"{name}: {one(code)}" for name, code in codes.items())


def wants_ankle_wrench(scenario: Path) -> bool:
    """Whether a run of ``scenario`` needs ``/foot/ankle_wrench``: its controller reads the ankle
    sensor (``zmp_source: ankle_sensor``), or its sim section asks for it."""
    doc = read_document(scenario)
    return (section(doc, "apc_controller").get("zmp_source") == "ankle_sensor"
            or bool(section(doc, "sim").get("publish_ankle_wrench", False)))


#: [Hz] /sim/foot_pose in a realtime run whose controller only checks the foot for a fall (the
#: paper's controllers): one per-step topic fewer for the sim, the controller and the recorder.
REALTIME_FOOT_POSE_RATE = 100.0


def foot_pose_rate(scenario: Path, sim_mode: str) -> float | None:
    """The ``foot_pose_rate`` [Hz] a run of ``scenario`` gives the sim, None for the sim's own
    (every step): `REALTIME_FOOT_POSE_RATE` in realtime unless the controller is the balance
    MPC (it reads the pose of every state) or the scenario's sim section sets the rate; in
    lockstep every step (the run is for analysis: the report's tilt on every step)."""
    doc = read_document(scenario)
    if (sim_mode != "realtime" or "foot_pose_rate" in section(doc, "sim")
            or section(doc, "apc_controller").get("balance.method", "none") == "mpc"):
        return None
    return REALTIME_FOOT_POSE_RATE


def pose_every(scenario: Path, sim_mode: str, time_step: float) -> int:
    """Steps between two ``/sim/foot_pose`` messages of a run of ``scenario``: at the rate
    `foot_pose_rate` gives the sim, else the scenario's own ``foot_pose_rate``, else every
    step (``time_step`` [s]: the sim's)."""
    rate = foot_pose_rate(scenario, sim_mode)
    if rate is None:
        rate = section(read_document(scenario), "sim").get("foot_pose_rate")
    return 1 if rate is None else publish_every(float(rate), time_step)


def loop_pinning(scenario: Path, allowed: Iterable[int] | None = None) -> dict[str, list[str]]:
    """The ``cpu`` arguments of the sim and the controller for a run of ``scenario``: one core
    each (`msg_tools.realtime.loop_cores` of ``allowed``, default this process's cores), in
    both modes, unless the scenario places either itself (``cpu`` in its ``sim`` or
    ``apc_controller`` section; -1 there: both float); nothing with fewer than two cores."""
    doc = read_document(scenario)
    cores = loop_cores(allowed)
    if cores is None or "cpu" in section(doc, "sim") or "cpu" in section(doc, "apc_controller"):
        return {"sim": [], "controller": []}
    return {"sim": ["-p", f"cpu:={cores[0]}"], "controller": ["-p", f"cpu:={cores[1]}"]}


def node_commands(
    scenario: Path, mode: str | None, bag_dir: Path, sim_mode: str = "lockstep",
    duration: float = 0.0,
) -> dict[str, list[str]]:
    """The command line of each node for one run (``mode``: the controller's, None for the
    scenario's; ``duration`` [s]: the sim pauses there, 0: never). Each node runs under
    `apc_controller.child`, so it stops if we are killed. The sim publishes
    ``/foot/ankle_wrench`` when the run needs it (`wants_ankle_wrench`), ``/sim/foot_pose`` at
    `foot_pose_rate`; the sim and the controller get a core each (`loop_pinning`)."""
    py = sys.executable
    params = ["--ros-args", "--params-file", str(scenario)]
    ankle = "true" if wants_ankle_wrench(scenario) else "false"

    def node(name: str, *args: str) -> list[str]:
        return [py, "-m", "apc_controller.child", NODE_MODULES[name], *args]

    controller_mode = [] if mode is None else ["-p", f"mode:={mode}"]
    # Lockstep: the run is for analysis and the sim waits for every answer anyway, so every
    # state is explained (the report's metrics and figures on every step); realtime: the
    # controller's explain_period (the scenario's, else 0.01 s), its loop first.
    explain = ["-p", "explain_period:=0.0"] if sim_mode == "lockstep" else []
    rate = foot_pose_rate(scenario, sim_mode)
    pose = [] if rate is None else ["-p", f"foot_pose_rate:={rate!r}"]
    pins = loop_pinning(scenario)
    return {
        "sim": node("sim", *params, "-p", "start_paused:=true", "-p", f"mode:={sim_mode}",
                    "-p", f"pause_at:={float(duration)!r}",
                    "-p", f"publish_ankle_wrench:={ankle}", *pose, *pins["sim"]),
        "disturbance": node("disturbance", *params),
        # Its counts at 4 Hz: the bringup stops it once they stand still (see _quiesce).
        "recorder": node("recorder", "-o", str(bag_dir), "--diagnostics-period",
                         str(RECORDER_REPORT_PERIOD)),
        # Neither needs use_sim_time (the controller steps on stamps, the disturbance node reads
        # /clock itself): each use_sim_time node pays for every /clock message.
        "controller": node("controller", *params, *controller_mode, *explain,
                           *pins["controller"]),
    }


class Monitor(Watcher):
    """A small node of the bringup's own: waits for the graph, unpauses, watches /clock."""

    def __init__(self, domain_id: int) -> None:
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Bool, String
        from std_srvs.srv import SetBool

        super().__init__("bringup", domain_id)
        self._sim_time = 0.0
        self._clock = ClockReader(self.context, "bringup_clock")  # 1 kHz: read on demand
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(String, "/sim/accepted_pushes", self._on_accepted, latched)
        self.node.create_subscription(String, COUNTS_TOPIC, self._on_counts, 10)
        self.node.create_subscription(Bool, "/apc/ready", self._on_ready, latched)
        self.pushes_accepted = 0  # as the sim lists them on /sim/accepted_pushes
        self.push_steps: tuple[int, ...] = ()  # their start steps
        self.recorded: dict[str, int] = {}  # messages per topic, as the recorder reports them
        # The controller answered state 0 with its foot wrench (the wrench topic has matched):
        # its /apc/ready.
        self.controller_wrench_ready = False
        self._pause = self.node.create_client(SetBool, "/sim/set_pause")
        self._set_bool = SetBool

    @property
    def sim_time(self) -> float:
        """The sim time of the newest /clock [s] (0 before the first)."""
        newest = self._clock.poll()
        if newest is not None:
            self._sim_time = newest * 1e-9
        return self._sim_time

    def close(self) -> None:
        self._clock.close()
        super().close()

    def step(self, time_step: float) -> int:
        """The sim's step, from the last /clock (steps of ``time_step`` [s])."""
        return round(self.sim_time / time_step)

    def _on_accepted(self, msg: Any) -> None:
        try:
            accepted = accepted_from_json(msg.data)
        except PushRejectedError:
            return
        self.pushes_accepted = len(accepted)
        self.push_steps = tuple(sorted(start for _, start in accepted))

    def _on_counts(self, msg: Any) -> None:
        try:
            self.recorded = counts_from_json(msg.data)
        except ValueError:
            return  # not in the recorder's format: the counts stay as they were

    def _on_ready(self, msg: Any) -> None:
        self.controller_wrench_ready = bool(msg.data)

    def graph_ready(self, scheduled_pushes: int, step_topics: tuple[str, ...]) -> bool:
        """Sim, controller and recorder are connected, and the sim holds the push schedule.

        Seen in the graph is not matched, and a match is per topic and per side: only a message
        that arrived proves a connection. So this waits for the messages themselves: the sim's
        acknowledgement of every scheduled push (the disturbance node re-sends until it sees
        it), the recorder's count of at least one message on every topic of a run (the sim
        re-sends state 0 and the controller re-sends its answer while paused, so each one
        arrives once its match is complete), and the controller's report that it answered
        state 0 with its own foot wrench. The controller -> sim command needs no check: the sim
        does not step before its first command, whenever that arrives.
        """
        names = set(self.node.get_node_names())
        return (
            {"sim", "apc_controller", "disturbance", "recorder"} <= names
            and self.pushes_accepted >= scheduled_pushes
            and self._pause.service_is_ready()
            and self.node.count_subscribers("/joint_states") >= 2  # controller + recorder
            and self.node.count_subscribers("/apc/active") >= 1  # the recorder
            and self.node.count_subscribers("/sim/applied_wrench") >= 1
            # Seen here is not matched there: the recorder must have got the sim's repeated
            # state 0, the controller's answer to it and its latched polygon, or the bag could
            # start at step 1.
            and all(self.recorded.get(t, 0) >= 1
                    for t in (*step_topics, *RECORDED_BEFORE_START))
            # Nor does a matched /joint_states mean a matched /foot/wrench: without it the
            # first steps would run with no measured ZMP.
            and self.controller_wrench_ready
        )

    def set_pause(self, paused: bool, timeout: float = 5.0) -> bool:
        return self._call_pause(paused, timeout) is not None

    def pause_sim(self, timeout: float = 5.0) -> int | None:
        """Pause the sim; returns the stamp [ns] of the last state it published (from its
        answer, `sim_bridge.sim_settings.pause_answer`), or None without an answer."""
        message = self._call_pause(True, timeout)
        return paused_stamp_ns(message) if message is not None else None

    def _call_pause(self, paused: bool, timeout: float) -> str | None:
        response = self.call_client(self._pause, self._set_bool.Request(data=paused), timeout)
        return response.message if response is not None and response.success else None


def start_child(name: str, cmd: list[str], env: dict[str, str], log_dir: Path) -> Child:
    """Start one node, its output to ``log_dir/<name>.log``, in a session of its own (a
    Ctrl-C in the terminal reaches only us; we stop the children in order)."""
    log_path = log_dir / f"{name}.log"
    log = open(log_path, "wb")  # noqa: SIM115 - the child keeps it; closed when we exit
    env = dict(env, **{PARENT_PID_ENV: str(os.getpid())})  # for apc_controller.child
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    return Child(name, proc, log_path)


def stop_children(children: dict[str, Child], timeout: float = 5.0) -> dict[str, int]:
    """SIGINT each child in STOP_ORDER, SIGKILL what does not stop within ``timeout``."""
    codes: dict[str, int] = {}
    for name in STOP_ORDER:
        child = children.get(name)
        if child is None:
            continue
        if child.alive():
            child.proc.send_signal(signal.SIGINT)
            try:
                child.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                child.proc.kill()
                child.proc.wait(timeout)
        codes[name] = child.proc.returncode
    return codes


def _dead(children: dict[str, Child]) -> Child | None:
    return next((c for c in children.values() if not c.alive()), None)


def run_ros(
    scenario: Path,
    mode: str,
    duration: float,
    output: Path,
    domain_id: int,
    stopper: Stopper,
    scheduled_pushes: int = 0,
    startup_timeout: float = 60.0,
    sim_mode: str = "lockstep",
    time_step: float = 0.001,
    status: StatusLine | None = None,
) -> Path:
    """One run over ROS 2; returns the bag directory.

    The simulator starts paused and is unpaused only once every node is connected and the sim
    reports holding all ``scheduled_pushes`` (so reruns are identical, pushes included); it
    pauses itself at ``duration`` [s] (steps of ``time_step`` [s]). While it runs, ``status``
    shows the sim time, the real-time factor and the pushes applied (default: none shown).

    Raises:
        BringupError: a node died or the system did not come up.
    """
    output.mkdir(parents=True, exist_ok=True)
    bag_dir = output / "bag"
    if bag_dir.exists():
        raise BringupError(f"{bag_dir} exists already: choose another --output or remove it")
    log_dir = output / "logs"
    log_dir.mkdir(exist_ok=True)
    env = child_env(domain_id)
    step_topics = run_topics(wants_ankle_wrench(scenario))
    before_start = (*step_topics, *RECORDED_BEFORE_START)
    status = status if status is not None else StatusLine("apc_bringup", mode="off")
    children: dict[str, Child] = {}
    monitor = Monitor(domain_id)
    finished = False
    try:
        for name, cmd in node_commands(scenario, mode, bag_dir, sim_mode, duration).items():
            children[name] = start_child(name, cmd, env, log_dir)
        deadline = time.monotonic() + startup_timeout
        while not monitor.graph_ready(scheduled_pushes, step_topics):
            _check(children, stopper)
            if time.monotonic() > deadline:
                raise BringupError(
                    f"nodes not connected within {startup_timeout:.0f} s; up: "
                    f"{sorted(monitor.node.get_node_names())}; pushes held by the sim: "
                    f"{monitor.pushes_accepted}/{scheduled_pushes}; recorded so far: "
                    f"{ {t: monitor.recorded.get(t, 0) for t in before_start} }; "
                    f"controller has the foot wrench: {monitor.controller_wrench_ready}")
            monitor.spin(0.1)
        if not monitor.set_pause(False):
            _check(children, stopper)  # a node that died meanwhile is the cause to report
            raise BringupError("/sim/set_pause did not unpause the simulator")
        # Stuck means no sim-time progress for STALL_TIMEOUT of wall time; a slow (loaded)
        # machine that keeps stepping is not stuck, however slow.
        last_time, last_progress = monitor.sim_time, time.monotonic()
        last_step = round(duration / time_step)
        started = (last_progress, last_time)
        while monitor.step(time_step) < last_step:
            _check(children, stopper)
            now = time.monotonic()
            if status.due():
                status.show(_progress_line(monitor, time_step, duration, started, now))
            if monitor.sim_time > last_time:
                last_time, last_progress = monitor.sim_time, now
            elif now - last_progress > STALL_TIMEOUT:
                raise BringupError(f"sim time stuck at {monitor.sim_time:.3f} s for "
                                   f"{STALL_TIMEOUT:.0f} s of wall time: the loop is stuck")
            monitor.spin(0.05)
        finished = True
        status.show(_progress_line(monitor, time_step, duration, started, time.monotonic()),
                    force=True)
    finally:
        status.close()
        # However the run ends (its duration, a signal, a dead node): freeze the sim first and
        # wait until the recorder's counts stop growing (a recorder starved of CPU can be
        # seconds behind), so the bag ends where the run did; on a signal or an error, briefly.
        dead = _dead(children)
        if finished:
            settle = RECORDER_SETTLE_TIMEOUT
        elif dead is not None:
            settle = RECORDER_SETTLE_AFTER_DEATH
        else:
            settle = RECORDER_SETTLE_ON_SIGNAL
        # A dead controller's answers cannot come any more: then wait for the sim's topics.
        every = {"/sim/foot_pose": pose_every(scenario, sim_mode, time_step)}
        _quiesce(monitor, children, time_step, settle, step_topics, every,
                 answers=sim_mode == "lockstep",
                 answers_lost=dead is not None and dead.name == "controller")
        codes = stop_children(children)
        monitor.close()
    failed = {n: c for n, c in codes.items() if c not in (0, -signal.SIGINT, 130)}
    if failed:
        raise BringupError(f"nodes exited with errors {exit_codes_text(failed)}; logs in "
                           f"{log_dir}")
    return bag_dir


def _progress_line(monitor: Monitor, time_step: float, duration: float,
                   started: tuple[float, float], now: float) -> str:
    """``sim 3.250/10.000 s (32 %), RTF 1.42, pushes 1/3 applied``: where the run is, the
    real-time factor since the unpause (sim time over wall time)."""
    wall0, sim0 = started
    sim = monitor.sim_time
    rtf = (sim - sim0) / (now - wall0) if now > wall0 else 0.0
    step = round(sim / time_step)
    applied = sum(1 for start in monitor.push_steps if start <= step)
    line = f"sim {sim:.3f}/{duration:.3f} s ({100 * sim / duration:.0f} %), RTF {rtf:.2f}"
    if monitor.push_steps:
        line += f", pushes {applied}/{len(monitor.push_steps)} applied"
    return line


def _quiesce(monitor: Monitor, children: dict[str, Child], time_step: float,
             timeout: float, step_topics: tuple[str, ...], every: Mapping[str, int],
             answers: bool = True, answers_lost: bool = False) -> None:
    """Pause the sim (if it is still there), then spin until the recorder holds every step up to
    the sim's last one on every per-step topic of the run, ``step_topics`` (the answer to the
    last state may be missing; ``answers`` False: the sim's topics only, as in realtime, where a
    late controller skips states; a topic in ``every`` comes on the steps that are multiples of
    its value, e.g. ``/sim/foot_pose`` at a lower ``foot_pose_rate``), at most ``timeout`` [s];
    if it does not, say which topics fall short (the report then lists the holes).
    ``answers_lost``: the controller died, so its answers are not waited for past
    `RECORDER_SETTLE_ON_SIGNAL` (the ones in flight arrive by then), but the ones the recorder
    lacks are named."""
    sim = children.get("sim")
    if sim is None or not sim.alive():
        return
    # Counted against the steps: not a topic published on change (the push), which holds few.
    checked = [t for t in step_topics if t not in ON_CHANGE_TOPICS
               and (answers or answers_lost or t not in ANSWER_TOPICS)]  # fmt: skip
    sim_only = [t for t in checked if t not in ANSWER_TOPICS]
    missing: dict[str, tuple[int, int]] = {}
    try:
        # The sim's answer names its last state: /clock can reach us late (a reader short of
        # CPU gets a lost sample, and the ones after it, only on the writer's next heartbeat),
        # and a last state missed here would let the recorder's copy of it be cut off.
        stamp = monitor.pause_sim(timeout=2.0)
        paused_at = 0 if stamp is None else round(stamp * 1e-9 / time_step)
        monitor.spin(0.1)  # the last /clock
        recorder = children.get("recorder")
        start = time.monotonic()
        deadline = start + timeout
        while recorder is not None and recorder.alive():
            waited = (sim_only if answers_lost and time.monotonic() - start
                      > min(timeout, RECORDER_SETTLE_ON_SIGNAL) else checked)
            # The sim publishes a step's topics together, so a step that the recorder holds on
            # one of them was published on all (a pause answer lost under load, a /clock that
            # lags, must not cut the step short on the others).
            held = max((monitor.recorded.get(t, 0) - 1 for t in sim_only), default=0)
            states = max(monitor.step(time_step), paused_at, held) + 1  # steps 0..k
            wanted = {t: (states - 1) // every.get(t, 1) + 1 - (t in ANSWER_TOPICS)
                      for t in checked}  # fmt: skip
            missing = {t: (monitor.recorded.get(t, 0), n) for t, n in wanted.items()
                       if monitor.recorded.get(t, 0) < n}  # fmt: skip
            if not set(missing) & set(waited) or time.monotonic() > deadline:
                break
            monitor.spin(0.05)
    except Exception:  # noqa: BLE001 - stopping the children matters more than this
        pass
    if missing:
        print(f"[apc_bringup] warning: the recorder did not get every step within {timeout:g} s: "
              + ", ".join(f"{t} {n}/{want}" for t, (n, want) in sorted(missing.items()))
              + ("; the dead controller's answers it lacks are lost"
                 if answers_lost and set(missing) & set(ANSWER_TOPICS) else ""),
              file=sys.stderr)


def _check(children: dict[str, Child], stopper: Stopper) -> None:
    if stopper.requested:
        raise KeyboardInterrupt
    dead = _dead(children)
    if dead is not None:
        raise BringupError(
            f"node '{dead.name}' died (exit code {dead.proc.returncode}); its last lines:\n"
            f"{dead.tail()}"
        )


def claim_outputs(outputs: list[Path], overwrite: bool) -> None:
    """Make sure no run's bag will be written over by surprise, before any node starts.

    An output folder that holds a ``bag`` from an earlier run is refused, or, with
    ``overwrite``, emptied of that run (its bag and node logs; the report files are rewritten
    by the new run). Every output is checked before anything is removed.

    Raises:
        BringupError: an output holds a bag and ``overwrite`` is False.
    """
    held = [out / "bag" for out in outputs if (out / "bag").exists()]
    if held and not overwrite:
        raise BringupError(
            f"{held[0]} exists already (an earlier run): choose another --output, remove it, "
            "or pass --overwrite to replace it"
        )
    for bag in held:
        for old in (bag, bag.parent / "logs"):
            if old.is_dir():
                shutil.rmtree(old)
            elif old.exists():
                old.unlink()
        print(f"[apc_bringup] --overwrite: removed the earlier run's bag and logs in {bag.parent}")


def _domain(arg: int | None) -> int:
    if arg is not None:
        return arg
    env = os.environ.get("ROS_DOMAIN_ID", "")
    return int(env) if env.isdigit() and 1 <= int(env) <= 101 else DEFAULT_DOMAIN_ID


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="apc_bringup", description=__doc__.split("\n\n")[0])
    parser.add_argument("scenario", type=Path, help="scenario YAML (ROS 2 parameters file)")
    parser.add_argument("--duration", type=float, help="sim time to run [s] (default: scenario)")
    parser.add_argument("--output", type=Path, default=Path("runs/latest"), help="output folder")
    parser.add_argument("--mode", choices=("id", "apc"), help="controller mode (default: scenario)")
    parser.add_argument("--compare", action="store_true", help="run id and apc, compare them")
    parser.add_argument("--offline", action="store_true", help="one process, no ROS")
    parser.add_argument("--sim-mode", choices=("lockstep", "realtime"),
                        help="the simulator's mode (default: the scenario's sim.mode, else "
                             "lockstep)")
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID for the nodes (1..101)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the bag and logs of an earlier run in --output (without "
                             "it, an --output that holds a bag is refused before a node starts)")
    parser.add_argument("--progress", choices=MODES, default="auto",
                        help="progress while a run goes on: a live line on a terminal, a line "
                             "every --progress-interval otherwise (auto)")
    parser.add_argument("--progress-interval", type=float, default=5.0,
                        help="seconds between two progress lines (5)")
    args = parser.parse_args(argv)
    if not args.progress_interval > 0:
        parser.error(f"--progress-interval={args.progress_interval} must be > 0")
    if args.domain_id is not None and not 1 <= args.domain_id <= 101:
        parser.error(f"--domain-id={args.domain_id} must be in 1..101")
    if args.duration is not None and not args.duration > 0:
        parser.error(f"--duration={args.duration} must be > 0")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from apc_controller import report  # matplotlib is slow to import: only when needed

    try:
        # The whole scenario is checked here, before a node starts: a bad value is one line
        # naming it, not a node that dies at start-up.
        scenario = Scenario.from_file(args.scenario)
        doc = read_document(args.scenario)  # for the sim node's own mode
        duration = float(args.duration or scenario.duration)
        default_mode = args.mode or scenario.controller.mode
        sim_mode = args.sim_mode or section(doc, "sim").get("mode", "lockstep")
        if sim_mode not in ("lockstep", "realtime"):
            raise BringupError(f"sim.mode={sim_mode!r} must be lockstep or realtime")
        time_step = scenario.sim.time_step
        modes = ["id", "apc"] if args.compare else [default_mode]
        outputs = {mode: args.output / mode if args.compare else args.output for mode in modes}
        if not args.offline:
            claim_outputs(list(outputs.values()), args.overwrite)
        runs: dict[str, Path] = {}
        stopper = Stopper()
        stopper.install()
        try:
            for mode, out in outputs.items():
                print(f"[apc_bringup] {args.scenario} mode={mode} for {duration:g} s "
                      f"({'offline' if args.offline else sim_mode}) -> {out}")
                if args.offline:
                    report.write_offline_report(args.scenario, mode, duration, out)
                else:
                    bag = run_ros(args.scenario.resolve(), mode, duration, out,
                                  _domain(args.domain_id), stopper,
                                  scheduled_pushes=len(scenario.pushes),
                                  sim_mode=sim_mode, time_step=time_step,
                                  status=StatusLine("apc_bringup", sys.stdout, args.progress,
                                                    args.progress_interval))
                    report.write_report(bag, out, scenario=args.scenario)
                runs[mode] = out
        finally:
            stopper.restore()
        if args.compare:
            compared = report.compare_runs(runs, args.output, scenario=args.scenario)
            print(f"[apc_bringup] comparison in {args.output}; the page: {compared['page']}")
    except KeyboardInterrupt:
        print("[apc_bringup] interrupted: nodes stopped, bag finalized", file=sys.stderr)
        return 130
    except ApcError as exc:
        print(f"[apc_bringup] error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
