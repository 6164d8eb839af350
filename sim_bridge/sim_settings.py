"""The ``sim`` node's settings, ROS-free: its own parameters (`NODE_SPECS`, `NodeSettings`), the
whole parameter table with the `SimConfig` fields (`sim_param_specs`), the decimation of /clock
and /sim/foot_pose (`publish_every`), when a realtime step is due (`realtime_step_due_ns`), the
answer of its ``~/set_pause`` (`pause_answer`, `paused_stamp_ns`) and the event counters of its
/diagnostics (`Counters`)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from typing import Any

from msg_tools.errors import ConfigError
from msg_tools.params import ParamSpec, specs_from_dataclass
from msg_tools.realtime import MAX_WAKEUP_LATENCY_US, scheduling_specs

from .simulator import SimConfig

MODES = ("lockstep", "realtime")
TIMEOUT_TORQUES = ("zero", "damping")

#: Announced ranges of the SimConfig fields (SimConfig's own validation is the final word).
SIM_RANGES: dict[str, tuple[float, float]] = {
    "time_step": (1e-5, 0.01),
    "gravity": (0.0, 100.0),
    "lateral_friction": (0.0, 10.0),
    "spinning_friction": (0.0, 1.0),
    "rolling_friction": (0.0, 1.0),
    "fall_tilt_deg": (1e-3, 90.0),
    "max_push_force": (1e-3, 1e4),
    "actuator_time_constant": (0.0, 10.0),
    "actuator_delay": (0.0, 1.0),
}

NODE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "mode",
        "lockstep",
        "lockstep: wait for the command answering each state; realtime: 1 kHz wall clock",
        choices=MODES,
    ),
    ParamSpec(
        "command_timeout",
        0.5,
        "[s] lockstep: longest wait for a command; both modes: age of the last valid command"
        " beyond which the timeout torque is applied",
        range=(1e-3, 60.0),
    ),
    ParamSpec(
        "answer_window",
        0.5,
        "[fraction of time_step] realtime: a state published late (the sim woke late or is"
        " catching up) is given this long from its publish to be answered before the next step"
        " goes without its answer (0: the next step at its tick, answered or not); on schedule"
        " the tick comes later and nothing changes",
        range=(0.0, 0.9),
    ),
    ParamSpec(
        "start_paused", False, "start (and come back from ~/reset) paused; ~/set_pause false runs"
    ),
    ParamSpec(
        "timeout_torque",
        "zero",
        "torque after a command timeout: zero, or damping = -damping * v",
        choices=TIMEOUT_TORQUES,
    ),
    ParamSpec("damping", 0.1, "[N·m·s/rad] joint damping of timeout_torque=damping", (0.0, 100.0)),
    ParamSpec(
        "pause_at",
        0.0,
        "[s] pause once the state of this sim time is published (0: never); a run of exactly"
        " pause_at / time_step steps",
        range=(0.0, 1e6),
    ),
    ParamSpec(
        "clock_rate",
        100.0,
        "[Hz] /clock publish rate (every round(1 / (clock_rate * time_step)) steps, and the step"
        " the sim pauses on); a rate at or above 1 / time_step: every step; at least 1 Hz (a"
        " disturbance node takes 1 s without /clock for no simulator)",
        range=(1.0, 1e6),
    ),
    ParamSpec(
        "foot_pose_rate",
        1000.0,
        "[Hz] /sim/foot_pose publish rate (every round(1 / (foot_pose_rate * time_step)) steps);"
        " a rate at or above 1 / time_step: every step, what the balance MPC reads (apc_bringup"
        " asks for 100 Hz in realtime runs of the other controllers: a per-step topic costs the"
        " sim and each reader CPU at every step)",
        range=(1.0, 1e6),
    ),
    ParamSpec(
        "publish_ankle_wrench",
        False,
        "publish /foot/ankle_wrench (the ankle F/T sensor) every step: what a controller with"
        " zmp_source ankle_sensor reads (apc_bringup sets it then); off otherwise, since every"
        " per-step topic costs the sim and each reader CPU at every step",
    ),
    *scheduling_specs(" in realtime mode"),
)

def sim_param_specs() -> list[ParamSpec]:
    """Every parameter of the ``sim`` node: the node's own, then the SimConfig fields."""
    specs = list(NODE_SPECS)
    for spec in specs_from_dataclass(SimConfig(), ranges=SIM_RANGES):
        if spec.name == "urdf_path":  # keep "" = package default rather than this machine's path
            spec = replace(spec, default="")
        specs.append(spec)
    return specs


SIM_FIELDS = tuple(s.name for s in specs_from_dataclass(SimConfig()))


@dataclass(frozen=True)
class NodeSettings:
    """The node-level parameters, validated.

    Attributes:
        mode: ``lockstep`` or ``realtime``.
        command_timeout: [s], > 0.
        answer_window: [fraction of the time step] in [0, 0.9]: realtime, how long a state
            published late may wait for its answer before the next step (see the parameter).
        start_paused: paused after start-up and each reset.
        timeout_torque: ``zero`` or ``damping``.
        damping: [N·m·s/rad], >= 0.
        pause_at: [s], >= 0: pause once the state of this sim time is published (0: never).
        clock_rate: [Hz], > 0: how often /clock is published (see `publish_every`).
        foot_pose_rate: [Hz], > 0: how often /sim/foot_pose is published (`publish_every`).
        publish_ankle_wrench: publish ``/foot/ankle_wrench`` every step.
        realtime_priority: SCHED_FIFO priority 1-99 of the node's threads, 0: normal.
        cpu: core to pin the node's threads to, -1: any.
        cpu_wakeup_latency: [µs] CPU latency QoS request held in realtime mode, -1: none.
    """

    mode: str = "lockstep"
    command_timeout: float = 0.5
    answer_window: float = 0.5
    start_paused: bool = False
    timeout_torque: str = "zero"
    damping: float = 0.1
    pause_at: float = 0.0
    clock_rate: float = 100.0
    foot_pose_rate: float = 1000.0
    publish_ankle_wrench: bool = False
    realtime_priority: int = 50
    cpu: int = -1
    cpu_wakeup_latency: int = 0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"mode='{self.mode}' must be one of {', '.join(MODES)}")
        if self.timeout_torque not in TIMEOUT_TORQUES:
            raise ConfigError(
                f"timeout_torque='{self.timeout_torque}' must be one of "
                f"{', '.join(TIMEOUT_TORQUES)}"
            )
        if not (math.isfinite(self.command_timeout) and self.command_timeout > 0.0):
            raise ConfigError(f"command_timeout={self.command_timeout} s must be > 0")
        if not (math.isfinite(self.answer_window) and 0.0 <= self.answer_window <= 0.9):
            raise ConfigError(f"answer_window={self.answer_window} must be in [0, 0.9] (a "
                              "fraction of the time step: a sim without answers must catch up)")
        if not (math.isfinite(self.damping) and self.damping >= 0.0):
            raise ConfigError(f"damping={self.damping} N·m·s/rad must be >= 0")
        if not (math.isfinite(self.pause_at) and self.pause_at >= 0.0):
            raise ConfigError(f"pause_at={self.pause_at} s must be >= 0")
        for name in ("clock_rate", "foot_pose_rate"):
            rate = getattr(self, name)
            if not (math.isfinite(rate) and rate > 0.0):
                raise ConfigError(f"{name}={rate} Hz must be > 0")
        if not 0 <= self.realtime_priority <= 99:
            raise ConfigError(f"realtime_priority={self.realtime_priority} must be in 0..99")
        if not -1 <= self.cpu_wakeup_latency <= MAX_WAKEUP_LATENCY_US:
            raise ConfigError(f"cpu_wakeup_latency={self.cpu_wakeup_latency} µs must be in "
                              f"-1..{MAX_WAKEUP_LATENCY_US}")


def realtime_step_due_ns(
    tick_ns: int, answered: bool, published_ns: int, answer_window_ns: int
) -> int:
    """When a realtime step is due [ns, monotonic]: at its tick, but not before the state just
    published has had ``answer_window_ns`` to be answered, unless it was.

    On schedule the state goes out right after its tick, so its window ends before the next
    tick and the step is due at the tick. A state published late (the sim woke late, or its
    step is a catch-up of steps left behind) would otherwise be stepped past at once, its
    answer certain to miss: a hiccup of the simulator counted against the controller, whose
    next state then also comes early. With the window the sim gets back on schedule over the
    next steps (a step and an answer take a fraction of the period), and the ticks stay those
    of the wall clock.

    Args:
        tick_ns: the step's tick. answered: the state's answer has arrived.
        published_ns: when the state was published. answer_window_ns: the window [ns] (>= 0).
    """
    if answered or answer_window_ns <= 0:
        return tick_ns
    return max(tick_ns, published_ns + answer_window_ns)


def publish_every(rate: float, time_step: float) -> int:
    """Steps between two messages of a topic published at ``rate`` [Hz] by a sim stepping
    ``time_step`` [s]: ``round(1 / (rate * time_step))``, at least 1 (a rate at or above
    ``1 / time_step``: every step, as gz-sim does for /clock); the topic goes out on the steps
    that are multiples of it, state 0 included.

    /clock (``clock_rate``, 100 Hz by default) costs every ``use_sim_time`` node a callback per
    message (280 µs of CPU per ms at 1 kHz for an rclpy node here), and no node of this package
    needs it at the step rate: the controller steps on the states' stamps, the disturbance node
    and the bringup read the newest /clock when they need it; 100 Hz keeps sim-time timers at
    10 ms resolution. /sim/foot_pose (``foot_pose_rate``, every step by default) feeds the
    controller's fall check, which 10 ms do not change, and the balance MPC, which needs it
    every step.
    """
    return max(1, round(1.0 / (rate * time_step)))


_PAUSE_STAMP = re.compile(r"\(last state stamped (\d+) ns\)")


def pause_answer(paused: bool, stamp_ns: int) -> str:
    """The message of a ``~/set_pause`` response: where the sim stands, its last published state
    included, e.g. ``paused at t = 0.313 s (last state stamped 313000000 ns)``. Once the
    response is sent, a paused sim publishes no new state (the service is served between
    steps), so a caller knows the last step every state topic will hold."""
    return (f"{'paused' if paused else 'running'} at t = {stamp_ns * 1e-9:g} s "
            f"(last state stamped {stamp_ns} ns)")  # fmt: skip


def paused_stamp_ns(message: str) -> int | None:
    """The last state's stamp [ns] in a `pause_answer` message; None in any other message."""
    match = _PAUSE_STAMP.search(message)
    return int(match.group(1)) if match else None


def settings_from_values(values: dict[str, Any]) -> tuple[NodeSettings, SimConfig]:
    """Parameter values -> (NodeSettings, SimConfig).

    Raises:
        ConfigError: the reason, naming the parameter.
    """
    node = NodeSettings(**{s.name: values[s.name] for s in NODE_SPECS})
    sim = SimConfig.from_params({name: values[name] for name in SIM_FIELDS})
    return node, sim


@dataclass
class Counters:
    """Cumulative event counts since start-up (never reset, so rates survive ~/reset)."""

    steps: int = 0
    sim_ns: int = 0  #: sim time advanced [ns]
    commands: int = 0  #: valid commands received
    rejected: int = 0  #: malformed commands
    stale: int = 0  #: commands stamped after the current state (ignored)
    missed: int = 0  #: lockstep waits that hit command_timeout
    late: int = 0  #: realtime steps taken without the answer to their state
    outdated: int = 0  #: realtime commands that arrived after their state was stepped past
    timeout_steps: int = 0  #: steps with the timeout torque
    clamped_steps: int = 0  #: steps with at least one torque clamped
    pushes: int = 0  #: pushes accepted
    pushes_dropped: int = 0  #: push requests dropped
    cancels: int = 0
    overruns: int = 0  #: realtime schedule resynchronisations (loop far behind)
    push_messages: int = 0  #: /sim/applied_wrench messages of distinct stamps (on change)

    def copy(self) -> Counters:
        return replace(self)
