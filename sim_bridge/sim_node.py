"""``apc_sim``: the PyBullet simulator as a ROS 2 node (node name ``sim``).

Topics (docs/DESIGN.md; every state message of step k carries the stamp ``t_k = k * dt``):

- publishes ``/clock`` (rosgraph_msgs/Clock) every ``round(1 / (clock_rate * time_step))``
  steps (100 Hz by default, see `publish_every`), on the step it pauses on and when paused;
- publishes, every step, in this order: ``/foot/wrench`` (ground reaction on the foot at the
  sole origin, frame ``sole``), ``/sim/foot_pose`` (sole frame in ``world``; on the steps that
  are multiples of ``round(1 / (foot_pose_rate * time_step))``: every step by default, what the
  balance MPC needs; the fall check of the paper's controller is as good at 100 Hz, which
  ``apc_bringup`` asks for in realtime), ``/joint_states``
  (position [rad], velocity [rad/s], effort = torque applied over the last step [N·m], after
  the actuator model if ``actuator_time_constant`` / ``actuator_delay`` are set: it differs
  from the command then), then ``/foot/ankle_wrench`` (6-axis ankle sensor: the wrench the
  foot exerts on the leg, frame ``ankle_link``; only with ``publish_ankle_wrench``, which a
  controller with ``zmp_source: ankle_sensor`` needs). A controller that steps on
  the state finds the wrench and pose of the same stamp already there, and its answer does not
  wait for the topic it does not need (a controller on the ankle sensor pairs the state
  with its ankle wrench by stamp, which comes right after).
- publishes on change: ``/sim/applied_wrench`` (the push acting from this stamp on, until the
  next message: frame_id = pushed link, ``world`` if none, comma-separated links and the
  summed force if several; force in world axes [N], torque 0), with state 0 and on the first
  step of each change (a push's first step and the step after its last). It is a state stream
  (transient local, below): a reader that matches late is served every change it missed.
  /diagnostics counts them (``applied_wrench_messages``, distinct stamps).
- publishes once: ``/robot_description`` (std_msgs/String, transient local).
- publishes on each accepted request with an ``id`` and on each reset: ``/sim/accepted_pushes``
  (std_msgs/String, transient local, ``{"accepted": [[id, start_step], ...]}``: the requests
  accepted since the last reset). A request repeated with an id and push already accepted is
  acknowledged again, not applied twice, so a sender can re-send until it sees its id here (a
  message sent before the reader's side of the match is lost, whatever the writer's side says).
- publishes once per fall: ``/sim/fall`` (std_msgs/Header, transient local, 10 kept; stamp = the
  sim time of the step on which the foot tilt first exceeded ``fall_tilt_deg``, frame
  ``world``); after a ``~/reset`` a new fall is a new message. This is the fall for programs
  (`apc_report`, the sweep's re-check, the soak); /diagnostics says the same for a person.
- publishes at 1 Hz (wall clock), and at once when it pauses or falls: ``/diagnostics``.
- subscribes: ``/joint_commands`` (JointState name + effort; the stamp names the state it
  answers), ``/effort_controller/commands`` (Float64MultiArray ordered by ``joint_names``; it has
  no stamp, so it answers the latest published state), ``/sim/push`` (std_msgs/String JSON:
  ``{"id": 3, "link": "trunk", "force": [2, 0, 0], "offset": [0, 0, 0], "start": 2.5,
  "duration": 0.125}`` or ``{"cancel": true}``).
- services: ``~/reset`` (std_srvs/Trigger), ``~/set_pause`` (std_srvs/SetBool, true = pause).

QoS: every topic is reliable, keep-last: the state streams transient local, depth 1000 (= 1 s, so
that a lagging recorder loses nothing and a late one gets what it missed); commands and pushes
volatile, depth 10 and 100; ``/robot_description`` and
``/sim/accepted_pushes`` transient local, depth 1. Volatile and best-effort subscribers
(PlotJuggler, rclpy's own ``/clock`` subscription) still match. Lockstep needs reliability: a lost
state would cost a ``command_timeout``.

Stepping (one dedicated loop; ``executor.spin_once`` serves callbacks between steps):

- Both modes publish state 0 and do not step before the first valid command, nor while paused.
  The state streams are transient local (1000 deep): a reader that matches late, as any reader
  may (each topic and each side of a match completes on its own), is served what it missed.
  Until step 0 is taken, state 0 is re-sent every 0.1 s with the same stamp (a controller
  reads volatile, so one that matched late, or whose answer was lost to a reader of ours not
  yet matched, answers it again); later, while not stepping, only ``/clock`` is (so that
  ``use_sim_time`` nodes see a paused simulator). A repeat has the stamp of the original:
  subscribers key on it, and ``apc_record`` writes each stamp of a topic once.
- ``pause_at`` [s] > 0: the sim pauses once the state of that time is published (a run of
  exactly ``pause_at / time_step`` steps, ``apc_bringup`` uses it); ``~/set_pause false`` goes on.
- ``lockstep``: publish state k, wait for the command stamped ``t_k``, then step k with it. A
  malformed command stamped ``t_k`` also ends the wait (it is rejected and the last valid command
  is held). If nothing answers within ``command_timeout`` [s] the miss is counted and step k is
  taken with the fallback torque (below).
- ``realtime``: step on the wall clock at ``1/time_step`` Hz with the latest valid command; a step
  taken without the answer to its state counts as late; a command arriving after its state was
  stepped past counts as outdated. A state published late (the sim woke late, or catches up)
  keeps ``answer_window`` (a fraction of the step, 0.5) from its publish to be answered before
  the next step, instead of being stepped past at once (`realtime_step_due_ns`). Latency =
  arrival of the command stamped ``t_k`` minus the publish time of state k (both modes).
- Fallback: when the last valid command is older than ``command_timeout`` (wall clock), the step
  applies ``timeout_torque``: ``zero`` or ``damping`` (``-damping * v``), counted as timeout
  steps and reported as ERROR on /diagnostics while it lasts.
- Bad commands (non-finite, wrong length, unknown/duplicate/missing names) are never applied:
  throttled warning with the reason, counted, last valid command held. Commands stamped later
  than the current state (from before a ``~/reset``) are ignored and counted as stale.
- Pushes are checked (JSON shape, link, force limit, overlap) and added to the simulator's
  schedule; a push starting at or before the state already published starts on the next step
  (``/sim/applied_wrench`` of a published stamp never changes). Bad requests are dropped with a
  throttled warning and counted.

Parameters (declared with descriptors and ranges; loadable from ``config/sim.yaml``): ``mode``,
``command_timeout``, ``start_paused`` (paused after start-up and after each ``~/reset``),
``timeout_torque``, ``damping``, and every ``SimConfig`` field (see sim_bridge/simulator.py). An
invalid value is refused with the reason: at start-up the node logs it and exits with code 2; at
run time the SetParameters call fails. ``SimConfig`` fields changed at run time take effect on the
next ``~/reset`` (the simulator is rebuilt); the others take effect immediately.

/diagnostics levels (status ``sim: simulator``; counters are cumulative, levels use the last
1 s window):

- ERROR: the robot has fallen (until ``~/reset``), or the fallback torque is being applied
  (command timeout).
- WARN: in the window, a lockstep miss, a rejected command or a dropped push; realtime only:
  more than 1 % of the steps late, real-time factor below 0.9, or latency p99 above one step.
- OK otherwise (also while paused or waiting for the first command, which the message says).

Latency is reported per window (``latency_p50/p99 [ms]``) and over the whole run since start-up
(``latency_run_p50/p99/max [ms]``, percentiles from a 10 µs histogram, upper bin edge).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header, String
from std_srvs.srv import SetBool, Trigger

from msg_tools.cdr import (
    clock_cdr,
    joint_state_cdr,
    pose_stamped_cdr,
    raw_joint_command_to_efforts,
    stamp_from_cdr,
    wrench_stamped_cdr,
)
from msg_tools.conversions import (
    ConversionError,
    float64_array_to_efforts,
    ns_to_stamp,
    seconds_to_ns,
)
from msg_tools.diagnostics import FALL_TIME, FALLEN, SIM_STATUS, diagnostic_value
from msg_tools.errors import ConfigError
from msg_tools.params import format_help
from msg_tools.realtime import make_realtime
from msg_tools.ros_params import (
    accept_whole_numbers,
    declare_all,
    unknown_message,
    unknown_overrides,
)
from msg_tools.spin import node_main
from msg_tools.waiter import SubscriptionWaiter

from .push import (
    Push,
    PushRejectedError,
    accepted_to_json,
    push_request_from_json,
)
from .sim_settings import (
    Counters,
    pause_answer,
    publish_every,
    realtime_step_due_ns,
    settings_from_values,
    sim_param_specs,
)
from .simulator import Observation, SimConfig, Simulator

#: Accepted push ids listed on /sim/accepted_pushes (the newest; a sender re-sends within 1 s).
ACCEPTED_KEPT = 256
#: Re-send period while not stepping [ns] (see the module docstring).
RESEND_NS = 100_000_000
#: Diagnostics period [ns] (wall clock).
DIAGNOSTICS_NS = 1_000_000_000
#: Steps whose publish time is remembered for the latency measurement.
_RING = 4096
#: Latency samples kept per diagnostics window.
_LATENCY_WINDOW = 20_000
#: Whole-run latency histogram: bin width [ns] and bins (the last one holds everything above).
_HIST_NS = 10_000
_HIST_BINS = 10_000
#: Period of the executor's turn (services, parameter services) [ns]: a ``spin_once`` costs
#: 0.6-1 ms of CPU here (it rebuilds a wait set over every entity of the node, QoS event
#: handlers included); every 20 ms it was 11.5 % of the loop thread's busy time in a realtime
#: run (py-spy). A service call or parameter change is served within this.
SERVICE_NS = 100_000_000
#: Housekeeping (diagnostics, the executor's turn) this late [ns] takes its turn before a step
#: that is due (a sim that cannot keep up is always due).
HOUSEKEEPING_LATE_NS = 20_000_000
#: Longest single wait in the loop [ns] (keeps signals and shutdown responsive).
MAX_WAIT_NS = 100_000_000


class SimNode(Node):
    """The simulator node: one Simulator, its topics and services, driven by `run`."""

    def __init__(self) -> None:
        super().__init__("sim")
        specs = sim_param_specs()
        values = declare_all(self, specs)
        unknown = unknown_overrides(self)
        if unknown:
            raise ConfigError(unknown_message(unknown, [s.name for s in specs]))
        accept_whole_numbers(self, specs)
        self._values = values
        self._settings, sim_config = settings_from_values(values)
        self._pending_config: SimConfig | None = None
        self._scheduling_refused = ""
        self._sim: Simulator | None = None

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        # State streams keep 1 s of history: a reliable reader that lags (a recorder) is served
        # from it instead of losing samples when keep-last overwrites them, and a reader that
        # matches late (transient local) is served what it missed: each state is published once.
        stream = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
        latched = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self._pub_clock = self.create_publisher(Clock, "/clock", stream)
        self._pub_js = self.create_publisher(JointState, "/joint_states", stream)
        self._pub_foot = self.create_publisher(WrenchStamped, "/foot/wrench", stream)
        self._stream_qos = stream
        self._pub_ankle: Any = None  # created once publish_ankle_wrench asks for it
        self._pub_pose = self.create_publisher(PoseStamped, "/sim/foot_pose", stream)
        self._pub_push = self.create_publisher(WrenchStamped, "/sim/applied_wrench", stream)
        self._pub_urdf = self.create_publisher(String, "/robot_description", latched)
        # One message per fall (kept for late readers: a recorder, the report, a test).
        self._pub_fall = self.create_publisher(
            Header, "/sim/fall", QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        # What was accepted of the requests with an id: the senders' acknowledgement (a request
        # sent before its reader matched is lost; the sender re-sends what is not listed here).
        self._pub_accepted = self.create_publisher(String, "/sim/accepted_pushes", latched)
        self._accepted: dict[int, Push] = {}  # id -> push as requested, since the last reset
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", reliable)

        self._clock_cdr = clock_cdr(0)  # the last /clock, as sent (re-sent while not stepping)
        self._wrench6 = np.zeros(6)
        # The last /sim/applied_wrench sent (link, force x, y, z) and its stamp [ns].
        self._push_sent: tuple[str, float, float, float] | None = None
        self._push_sent_ns = -1

        self._counters = Counters()
        self._window = self._counters.copy()
        self._latency = np.zeros(_LATENCY_WINDOW)
        self._latency_n = 0
        # Whole-run latency (since start-up, never reset): histogram of _HIST_NS bins, and max.
        self._latency_hist = np.zeros(_HIST_BINS, dtype=np.int64)
        self._latency_max_ns = 0
        self._pub_ring_ns = np.zeros(_RING, dtype=np.int64)
        self._pub_ring_step = np.full(_RING, -1, dtype=np.int64)
        self._paused = self._settings.start_paused
        self._build(sim_config)

        self._subscriptions = [
            self.create_subscription(
                JointState, "/joint_commands", self._on_joint_command, reliable, raw=True
            ),
            self.create_subscription(
                Float64MultiArray, "/effort_controller/commands", self._on_array_command, reliable
            ),
            self.create_subscription(
                String,
                "/sim/push",
                self._on_push,
                QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
            ),
        ]
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_service(SetBool, "~/set_pause", self._on_set_pause)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        now = time.monotonic_ns()
        self._last_diag_ns = now
        self._next_diag_ns = now + DIAGNOSTICS_NS
        self._next_service_ns = now
        self._apply_scheduling()
        self.get_logger().info(
            f"simulating {sim_config.urdf_path} in {self._settings.mode} mode, dt = "
            f"{sim_config.time_step} s, joints {list(sim_config.joint_names)}"
            + (" (paused)" if self._paused else "")
        )

    # -- set-up ----------------------------------------------------------------------------------

    def _apply_scheduling(self) -> None:
        """SCHED_FIFO in both modes; the wake-up latency request in realtime mode only (in
        lockstep the controller, which holds it in both modes, keeps the cores awake for both).

        Lockstep too since 2026-12-25: with the sim and the controller on a core each
        (`msg_tools.realtime.loop_cores`), each core idles while the other node works, and the
        recorder and the tools run there; a sim under the normal policy shared its own core
        with them instead (lockstep RTF 1.23-1.93 against 2.02-2.40 in four alternating pairs
        of `make bench` runs, 0 messages lost either way). Floating, the two under FIFO had
        starved the recorder (9929 messages lost in a run at load 27, README)."""
        settings = self._settings
        realtime = settings.mode == "realtime"
        refused = make_realtime(settings.realtime_priority, settings.cpu,
                                settings.cpu_wakeup_latency if realtime else -1)
        if refused and refused != self._scheduling_refused:
            self.get_logger().warning(refused)
        self._scheduling_refused = refused

    def _build(self, config: SimConfig) -> None:
        """(Re)create the simulator for ``config`` and go back to step 0."""
        sim = Simulator(config)  # first: a config that fails to build leaves the old one running
        if self._sim is not None:
            self._sim.close()
        self._sim = sim
        self._config = config
        self._dt_ns = seconds_to_ns(config.time_step)
        self._clock_every = publish_every(self._settings.clock_rate, config.time_step)
        self._pose_every = publish_every(self._settings.foot_pose_rate, config.time_step)
        self._names = tuple(config.joint_names)
        self._n = len(self._names)
        self._cmd = np.zeros(self._n)
        self._tau = np.zeros(self._n)
        self._effort_limits = self._sim.effort_limits
        self._urdf_msg = String(data=Path(config.urdf_path).read_text())
        self._pub_urdf.publish(self._urdf_msg)
        self._restart(self._sim.observe())

    def _restart(self, obs: Observation) -> None:
        """Protocol state of a fresh run at step 0, and publish state 0."""
        self._obs = obs
        self._t_ns = obs.step * self._dt_ns
        self._have_cmd = False
        self._cmd[:] = 0.0
        self._cmd_wall_ns = -(2**62)
        self._started = False
        self._answered = False
        self._next_tick_ns = 0
        self._fall_time: float | None = None
        self._pub_ring_step[:] = -1
        self._latency_last_step = -1
        self._accepted.clear()
        self._publish_accepted()
        self._publish_state(time.monotonic_ns())

    def close(self) -> None:
        """Free the physics server."""
        if self._sim is not None:
            self._sim.close()

    # -- the loop --------------------------------------------------------------------------------

    def run(self, executor: SingleThreadedExecutor) -> None:
        """Step and publish until the context shuts down (the node's only loop).

        Commands and pushes are taken through `SubscriptionWaiter` (one rcl wait set on three
        subscriptions, about 60 µs a wait); the executor, whose ``spin_once`` rebuilds a wait set
        over every entity of the node (about 330 µs here), serves the services and parameter
        services every ``SERVICE_NS``.
        """
        waiter = SubscriptionWaiter(self.context, self._subscriptions)
        ok = self.context.ok
        while ok():
            now = time.monotonic_ns()
            # The housekeeping below runs while the loop waits for a step; a sim that cannot
            # keep up (each realtime step over its period) is always due, so it yields to
            # housekeeping once that is overdue by HOUSEKEEPING_LATE_NS: /diagnostics, the
            # services and the parameter services are never starved (seen: no status for over
            # 10 s).
            if self._step_due(now) and not self._housekeeping_overdue(now):
                self._step(now)
                continue
            if now >= self._next_diag_ns:
                self._publish_diagnostics(now)
            if now - self._last_pub_ns >= RESEND_NS:
                self._resend(now)
            if now >= self._next_service_ns:
                self._next_service_ns = now + SERVICE_NS
                executor.spin_once(timeout_sec=0.0)
                continue
            waiter.wait(self._wait_ns(now))

    def _housekeeping_overdue(self, now: int) -> bool:
        """The diagnostics or the executor's turn is more than `HOUSEKEEPING_LATE_NS` late."""
        return now - HOUSEKEEPING_LATE_NS >= min(self._next_diag_ns, self._next_service_ns)

    def _step_due(self, now: int) -> bool:
        if self._paused or not self._started:
            return False
        if self._settings.mode == "lockstep":
            return self._answered or now - self._wait_start_ns >= self._timeout_ns
        return now >= self._realtime_due_ns()

    def _wait_ns(self, now: int) -> int:
        """How long the loop may block before it has something to do [ns]."""
        deadline = min(self._next_diag_ns, self._last_pub_ns + RESEND_NS, self._next_service_ns)
        if self._started and not self._paused:
            if self._settings.mode == "lockstep":
                deadline = min(deadline, self._wait_start_ns + self._timeout_ns)
            else:
                deadline = min(deadline, self._realtime_due_ns())
        return min(max(deadline - now, 0), MAX_WAIT_NS)

    def _step(self, now: int) -> None:
        c = self._counters
        lockstep = self._settings.mode == "lockstep"
        if not self._answered:
            if lockstep:
                c.missed += 1
            else:
                c.late += 1
        if now - self._cmd_wall_ns > self._timeout_ns:
            c.timeout_steps += 1
            if self._settings.timeout_torque == "damping":
                np.multiply(self._obs.v, -self._settings.damping, out=self._tau)
            else:
                self._tau[:] = 0.0
        else:
            self._tau[:] = self._cmd
        obs = self._sim.step(self._tau)
        self._obs = obs
        c.steps += 1
        c.sim_ns += self._dt_ns
        if obs.clamped.any():
            c.clamped_steps += 1
        self._t_ns = obs.step * self._dt_ns
        if obs.fallen and self._fall_time is None:
            self._fall_time = obs.time
            self._publish_fall(self._t_ns)
            self._next_diag_ns = 0  # the ERROR at once (once the step is out), not up to 1 s on
        self._answered = False
        if self._pause_at_ns and self._t_ns >= self._pause_at_ns:
            self._paused = True  # the run is as long as asked: this state is its last
            self._next_diag_ns = 0  # its status at once: a run shorter than 1 s has one too
        if not lockstep:
            self._next_tick_ns += self._dt_ns
            if now - self._next_tick_ns > 20 * self._dt_ns:  # far behind: do not burst
                c.overruns += 1
                self._next_tick_ns = now + self._dt_ns
        self._publish_state(time.monotonic_ns())

    def _publish_fall(self, t_ns: int) -> None:
        """``/sim/fall``: the robot was found fallen at sim time ``t_ns`` [ns] (once per fall)."""
        sec, nanosec = divmod(t_ns, 1_000_000_000)
        self._pub_fall.publish(Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id="world"))

    def _publish_state(self, now: int) -> None:
        # Pre-serialized (msg_tools.conversions *_cdr): a third of the cost of message objects.
        obs, t = self._obs, self._t_ns
        self._clock_cdr = clock_cdr(t)
        if obs.step % self._clock_every == 0 or self._paused:
            self._pub_clock.publish(self._clock_cdr)
        # What the controller needs first, the state last of it: a controller stepping on the
        # state finds this step's wrench and pose; the rest follows the state.
        self._pub_foot.publish(wrench_stamped_cdr(t, "sole", obs.foot_wrench))
        if obs.step % self._pose_every == 0:
            self._pub_pose.publish(
                pose_stamped_cdr(t, "world", obs.foot_position, obs.foot_orientation)
            )
        self._pub_js.publish(
            joint_state_cdr(t, self._names, obs.q, obs.v, obs.tau_applied)
        )
        state_sent = time.monotonic_ns()
        if self._settings.publish_ankle_wrench:
            if self._pub_ankle is None:
                self._pub_ankle = self.create_publisher(WrenchStamped, "/foot/ankle_wrench",
                                                        self._stream_qos)
            self._pub_ankle.publish(wrench_stamped_cdr(t, "ankle_link", obs.ankle_wrench))
        # The push on change only (it holds from its stamp on): state 0 (and its re-sends,
        # same stamp) and the first step of each change, e.g. a push's first and last + 1.
        f = obs.push_force
        push = (obs.push_link, float(f[0]), float(f[1]), float(f[2]))
        if obs.step == 0 or push != self._push_sent:
            if t != self._push_sent_ns:
                self._counters.push_messages += 1
            self._push_sent, self._push_sent_ns = push, t
            w = self._wrench6
            w[:3] = f
            self._pub_push.publish(wrench_stamped_cdr(t, obs.push_link or "world", w))
        done = time.monotonic_ns()
        slot = obs.step % _RING
        self._pub_ring_step[slot] = obs.step
        self._pub_ring_ns[slot] = state_sent  # latency: from the state's publish
        self._last_pub_ns = done
        self._wait_start_ns = done

    def _resend(self, now: int) -> None:
        """Not stepping: repeat state 0 until it is stepped (a controller whose reader matched
        late, or whose answer was lost to a reader not yet matched, answers it again), else the
        clock (use_sim_time nodes see a paused simulator)."""
        if not self._started or self._obs.step == 0:
            self._publish_state(now)
        else:
            self._pub_clock.publish(self._clock_cdr)
            self._last_pub_ns = now

    @property
    def _pause_at_ns(self) -> int:
        return seconds_to_ns(self._settings.pause_at)

    def _realtime_due_ns(self) -> int:
        """The realtime step's due time: its tick, or later within the last state's answer
        window (`realtime_step_due_ns`; ``_wait_start_ns`` is when the state went out)."""
        window = round(self._settings.answer_window * self._dt_ns)
        return realtime_step_due_ns(self._next_tick_ns, self._answered, self._wait_start_ns, window)

    @property
    def _timeout_ns(self) -> int:
        return seconds_to_ns(self._settings.command_timeout)

    # -- commands --------------------------------------------------------------------------------

    def _on_joint_command(self, data: bytes) -> None:
        # raw=True: read from the CDR bytes, no message object (same checks as the message path).
        now = time.monotonic_ns()
        try:
            stamp = stamp_from_cdr(data)
        except ConversionError as exc:
            self._reject("/joint_commands", str(exc))
            return
        if stamp > self._t_ns:
            self._counters.stale += 1
            return
        answers = stamp == self._t_ns
        try:
            _, tau = raw_joint_command_to_efforts(data, self._names)
        except ConversionError as exc:
            self._reject("/joint_commands", str(exc))
        else:
            self._accept(tau, now)
        self._answer(stamp, answers, now)

    def _on_array_command(self, msg: Float64MultiArray) -> None:
        now = time.monotonic_ns()
        try:
            tau = float64_array_to_efforts(msg, self._n)
        except ConversionError as exc:
            self._reject("/effort_controller/commands", str(exc))
        else:
            self._accept(tau, now)
        self._answer(self._t_ns, True, now)

    def _accept(self, tau: np.ndarray, now: int) -> None:
        self._cmd[:] = tau
        self._cmd_wall_ns = now
        self._have_cmd = True
        self._counters.commands += 1
        if not self._started:
            self._started = True
            self._next_tick_ns = now  # realtime: first step right away
            self._wait_start_ns = now

    def _answer(self, stamp: int, answers: bool, now: int) -> None:
        if not self._started:
            return
        # Latency of every first answer to a state, on time or not.
        k = stamp // self._dt_ns
        slot = k % _RING
        if self._pub_ring_step[slot] == k and k != self._latency_last_step:
            latency_ns = now - self._pub_ring_ns[slot]
            if self._latency_n < _LATENCY_WINDOW:
                self._latency[self._latency_n] = latency_ns * 1e-9
                self._latency_n += 1
            self._latency_last_step = k
            self._latency_hist[min(latency_ns // _HIST_NS, _HIST_BINS - 1)] += 1
            if latency_ns > self._latency_max_ns:
                self._latency_max_ns = latency_ns
        if answers:
            self._answered = True
        elif self._settings.mode == "realtime":
            self._counters.outdated += 1

    def _reject(self, topic: str, reason: str) -> None:
        self._counters.rejected += 1
        self.get_logger().warning(
            f"rejected a command on {topic}: {reason}; holding the last valid command "
            f"({self._counters.rejected} rejected so far)",
            throttle_duration_sec=1.0,
        )

    # -- pushes ----------------------------------------------------------------------------------

    def _on_push(self, msg: String) -> None:
        try:
            request = push_request_from_json(msg.data)
            if request is None:
                self._sim.cancel_pushes()
                self._counters.cancels += 1
                return
            push = request.push
            if request.id is not None and self._accepted.get(request.id) == push:
                self._publish_accepted()  # a re-sent request: held already, acknowledge again
                return
            # State k is published: its applied wrench is final, so k + 1 is the first step free.
            earliest = self._sim.step_count + 1
            if push.start_step(self._sim.dt) < earliest:
                push = replace(push, start=earliest * self._sim.dt)
            self._sim.add_push(push)
            self._counters.pushes += 1
            if request.id is not None:
                self._accepted[request.id] = request.push
                while len(self._accepted) > ACCEPTED_KEPT:
                    del self._accepted[next(iter(self._accepted))]
                self._publish_accepted()
        except PushRejectedError as exc:
            self._counters.pushes_dropped += 1
            text = msg.data if len(msg.data) < 200 else msg.data[:200] + "..."
            self.get_logger().warning(
                f"dropped push request {text!r}: {exc.reason} "
                f"({self._counters.pushes_dropped} dropped so far)",
                throttle_duration_sec=1.0,
            )

    def _publish_accepted(self) -> None:
        dt = self._config.time_step
        self._pub_accepted.publish(String(data=accepted_to_json(
            [(i, p.start_step(dt)) for i, p in self._accepted.items()])))

    # -- services --------------------------------------------------------------------------------

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        try:
            if self._pending_config is not None and self._pending_config != self._config:
                config, self._pending_config = self._pending_config, None
                self._build(config)
                what = "rebuilt with the new parameters"
            else:
                self._restart(self._sim.reset())
                what = "reset"
        except ConfigError as exc:
            response.success = False
            response.message = f"reset failed: {exc}"
            return response
        self._paused = self._settings.start_paused
        response.success = True
        response.message = (
            f"{what}: t = 0, q = {list(self._config.initial_positions)}, pushes cleared"
            + (", paused" if self._paused else "")
        )
        return response

    def _on_set_pause(self, request: SetBool.Request, response: SetBool.Response) -> Any:
        if request.data != self._paused:
            self._paused = request.data
            if self._paused:  # where it stopped, now (not at the next decimated /clock)
                self._pub_clock.publish(self._clock_cdr)
                self._next_diag_ns = 0  # and "paused" on /diagnostics now, not up to 1 s on
            now = time.monotonic_ns()
            self._wait_start_ns = now  # a lockstep wait starts again after a pause
            self._next_tick_ns = now
            if not self._paused and self._have_cmd:
                self._cmd_wall_ns = now  # the pause does not age the last command
        response.success = True
        response.message = pause_answer(self._paused, self._t_ns)
        return response

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        values = dict(self._values)
        for param in params:
            values[param.name] = param.value
        try:
            settings, config = settings_from_values(values)
        except (ConfigError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self._values = values
        mode_changed = settings.mode != self._settings.mode
        if mode_changed:
            now = time.monotonic_ns()
            self._next_tick_ns = now
            self._wait_start_ns = now
        self._settings = settings
        self._clock_every = publish_every(settings.clock_rate, self._config.time_step)
        self._pose_every = publish_every(settings.foot_pose_rate, self._config.time_step)
        if mode_changed:
            self._apply_scheduling()
        if config != self._config:
            self._pending_config = config
            self.get_logger().info("simulator parameters changed: they apply on the next ~/reset")
        return SetParametersResult(successful=True)

    # -- diagnostics -----------------------------------------------------------------------------

    def _run_latency_ms(self) -> tuple[float, float]:
        """p50 and p99 of every latency since start-up [ms], to the histogram's 10 µs (the
        upper edge of the bin), NaN before the first answer."""
        counts = np.cumsum(self._latency_hist)
        total = counts[-1]
        if total == 0:
            return math.nan, math.nan
        bins = np.searchsorted(counts, (0.5 * total, 0.99 * total))
        return tuple(float((b + 1) * _HIST_NS * 1e-6) for b in bins)  # type: ignore[return-value]

    def _publish_diagnostics(self, now: int) -> None:
        c, w = self._counters, self._window
        wall = max(now - self._last_diag_ns, 1) * 1e-9
        steps = c.steps - w.steps
        rate = steps / wall
        rtf = (c.sim_ns - w.sim_ns) * 1e-9 / wall
        lat = self._latency[: self._latency_n]
        p50, p99 = (np.percentile(lat, (50, 99)) * 1e3) if len(lat) else (math.nan, math.nan)
        run_p50, run_p99 = self._run_latency_ms()
        timeout_active = self._started and now - self._cmd_wall_ns > self._timeout_ns
        realtime = self._settings.mode == "realtime"
        if self._paused:
            state = "paused"
        elif not self._started:
            state = "waiting for the first command"
        else:
            state = "running"

        errors, warnings = [], []
        if self._fall_time is not None:
            errors.append(f"fallen at t = {self._fall_time:.3f} s")
        if timeout_active and not self._paused:
            errors.append(f"command timeout: applying {self._settings.timeout_torque} torque")
        if c.missed > w.missed:
            warnings.append(f"{c.missed - w.missed} lockstep commands missed")
        if c.rejected > w.rejected:
            warnings.append(f"{c.rejected - w.rejected} commands rejected")
        if c.pushes_dropped > w.pushes_dropped:
            warnings.append(f"{c.pushes_dropped - w.pushes_dropped} push requests dropped")
        if realtime and state == "running":
            if steps and (c.late - w.late) > 0.01 * steps:
                warnings.append(f"{c.late - w.late} of {steps} steps late")
            if rtf < 0.9:
                warnings.append(f"real-time factor {rtf:.2f}")
            if math.isfinite(p99) and p99 > self._config.time_step * 1e3:
                warnings.append(f"latency p99 {p99:.2f} ms")
        if errors:
            level, message = DiagnosticStatus.ERROR, "; ".join(errors + warnings)
        elif warnings:
            level, message = DiagnosticStatus.WARN, "; ".join(warnings)
        else:
            level, message = DiagnosticStatus.OK, state

        values = {
            "mode": self._settings.mode,
            "state": state,
            "sim_time [s]": f"{self._t_ns * 1e-9:.3f}",
            "steps": c.steps,
            "step_rate [Hz]": f"{rate:.1f}",
            "real_time_factor": f"{rtf:.3f}",
            "commands_received": c.commands,
            "commands_rejected": c.rejected,
            "commands_stale": c.stale,
            "commands_missed": c.missed,
            "commands_late": c.late,
            "commands_outdated": c.outdated,
            "timeout_steps": c.timeout_steps,
            "timeout_active": timeout_active,
            "clamped_steps": c.clamped_steps,
            "pushes_accepted": c.pushes,
            "pushes_dropped": c.pushes_dropped,
            "push_cancels": c.cancels,
            "applied_wrench_messages": c.push_messages,
            FALLEN: self._fall_time is not None,
            FALL_TIME: "" if self._fall_time is None else f"{self._fall_time:.3f}",
            "latency_p50 [ms]": f"{p50:.3f}",
            "latency_p99 [ms]": f"{p99:.3f}",
            "latency_run_p50 [ms]": f"{run_p50:.3f}",
            "latency_run_p99 [ms]": f"{run_p99:.3f}",
            "latency_run_max [ms]": f"{self._latency_max_ns * 1e-6:.3f}",
            "latency_run_samples": int(self._latency_hist.sum()),
            "overruns": c.overruns,
        }
        status = DiagnosticStatus(
            level=level,
            name=SIM_STATUS,
            message=message,
            hardware_id="apc_leg",
            values=[
                KeyValue(key=k, value=diagnostic_value(v))
                for k, v in values.items()
            ],
        )
        array = DiagnosticArray(status=[status])
        ns_to_stamp(self._t_ns, array.header.stamp)
        self._pub_diag.publish(array)
        self._window = c.copy()
        self._latency_n = 0
        self._last_diag_ns = now
        self._next_diag_ns = now + DIAGNOSTICS_NS


def main(args: list[str] | None = None) -> int:
    """Entry point of ``apc_sim``: 0 on a clean shutdown, 2 on invalid parameters."""
    return node_main(
        "apc_sim",
        lambda: format_help("apc_sim", __doc__.split("\n\n")[0], sim_param_specs()),
        SimNode, args, config_errors=(ConfigError,),
    )  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
