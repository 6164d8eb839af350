"""apc_controller: the ROS 2 shell around `ApcController` (node name ``apc_controller``).

Answers every ``/joint_states`` message with one ``/joint_commands`` message (name + effort,
stamped with the state it answers) and publishes what the controller decided, stamped with the
state it explains, for the first state answered in each ``explain_period`` of sim time (0.01 s
by default, 100 Hz; 0: every state). Those four topics at 1 kHz cost the system 170 µs of CPU
per 1 ms step in realtime (13 % of it, README "Performance"), for a recording that does not need
them per step; `apc_bringup` asks for every state in lockstep, where the report and the figures
are computed on every step:

| topic | type | content |
|---|---|---|
| ``/joint_commands`` | sensor_msgs/JointState | torques [N·m] |
| ``/apc/zmp`` | geometry_msgs/PointStamped | measured ZMP [m], frame ``sole`` |
| ``/apc/zmp_model`` | geometry_msgs/PointStamped | model ZMP of the torques sent [m] |
| ``/apc/active`` | std_msgs/Bool | projection active on this step |
| ``/apc/reference`` | sensor_msgs/JointState | reference position [rad], velocity [rad/s] |
| ``/apc/support_polygon`` | geometry_msgs/PolygonStamped | polygon in use (transient local) |
| ``/apc/ready`` | std_msgs/Bool | inputs connected: the last answer used its state's own wrench |
| ``/diagnostics`` | diagnostic_msgs/DiagnosticArray | 1 Hz (wall clock) |

Inputs: ``/joint_states``, ``/foot/wrench`` or ``/foot/ankle_wrench`` (``zmp_source``; `apc_sim`
publishes the ankle sensor only with ``publish_ankle_wrench``, and a WARN here says so when it
is missing), and ``/sim/foot_pose`` for fall detection (a tilt above ``fall_tilt_deg`` latches
"fallen": from then on the node sends damping torques only, until time jumps back after a sim
reset).

The outputs are transient local (1000 deep): a reader that matches late gets every answer.
``/apc/ready`` is latched and sent on change (false at start-up; `apc_bringup` unpauses the sim
once it reads true).

Robustness: a malformed state is dropped and counted (never answered with a guess); a duplicate
stamp (the sim repeats a state until its answer arrives) is answered again with the same
command, without stepping twice; a state older than the
last one by at most ``OUT_OF_ORDER_NS`` (0.1 s) is late: dropped and counted
(``out_of_order_states``); time jumping back to 0 or further back (sim reset or restart) resets
the controller and clears the fall latch; a wrench that did not arrive before its state is
rejected and counted. A controller restarted after a SIGKILL can stay deaf to a running sim (a
Fast DDS shared-memory defect, README's reliability table): when ``/joint_states`` has a
publisher but nothing arrived for ``input_reconnect_after`` [s], the inputs are taken through a
new DDS participant (`msg_tools.inputs`; logged, counted as ``input_reconnects``).

Pairing (an exact time synchronizer, as message_filters' ``TimeSynchronizer``): each state is
answered with the foot wrench of the same stamp. The two topics are delivered independently, so
a state may arrive before its wrench; it then waits for it, at most ``wrench_timeout`` [s] of
wall time, or ``STARTUP_WRENCH_TIMEOUT`` (5 s) for the first state after start-up or a time jump,
when the wrench topic may still be matching (lockstep: the simulator waits for the answer;
realtime: a newer state replaces the waiting one, so the answer is always for the newest
complete pair). When the wait runs out, the
state is answered with the newest wrench, counted as ``stale_wrench``, and states are not held
again until a wrench arrives (a dead wrench topic costs one timeout, not one per state). A
non-finite wrench or a pose whose quaternion is not unit norm is rejected and counted. States
keep only their newest sample (depth 1): a node that falls behind a realtime sim answers the
current state, not a backlog. None of this raises out of a callback.

Diagnostics levels: ERROR when fallen; WARN when no state came for ``state_timeout`` [s], when
fallbacks or rejected inputs happened in the last period, or when the p99 of the control step
(`ApcController.step` alone, as `make bench` times it: not the waiting or the messages) exceeds
500 µs;
OK otherwise.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import replace
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, PolygonStamped, PoseStamped, WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from apc_controller.controller import ApcController, RobotState
from apc_controller.controller_config import ControllerConfig
from apc_controller.controller_params import PARAMETERS, config_from_params, config_to_params
from msg_tools.cdr import (
    bool_cdr,
    joint_state_cdr,
    point_stamped_cdr,
    pose_stamped_from_cdr,
    raw_joint_state_to_arrays,
    wrench_stamped_from_cdr,
)
from msg_tools.conversions import ConversionError, stamp_to_ns, vertices_to_polygon
from msg_tools.diagnostics import CONTROLLER_STATUS, FALLEN, WRENCH_READY, diagnostic_value
from msg_tools.errors import ApcError
from msg_tools.geometry import sole_tilt_of
from msg_tools.inputs import Inputs, InputSpec
from msg_tools.params import ParamSpec, format_help
from msg_tools.realtime import make_realtime, scheduling_specs
from msg_tools.ros_params import (
    accept_whole_numbers,
    declare_all,
    unknown_message,
    unknown_overrides,
)
from msg_tools.spin import node_main

NODE_PARAMETERS = (
    ParamSpec("state_timeout", 0.5, "silence on /joint_states reported after [s]", (0.001, 60.0)),
    ParamSpec("fall_tilt_deg", 15.0, "foot tilt that latches 'fallen' [deg]", (0.1, 90.0)),
    ParamSpec("fall_damping", 0.05, "damping torque gain once fallen [N·m·s/rad]", (0.0, 10.0)),
    ParamSpec("input_reconnect_after", 3.0,
              "/joint_states has a publisher but nothing came for this long: take the inputs "
              "through a new DDS participant [s] (0: never)", (0.0, 600.0)),
    ParamSpec("wrench_timeout", 0.1,
              "longest wait of a state for the foot wrench of its stamp [s] (wall clock)",
              (0.0, 10.0)),
    ParamSpec("explain_period", 0.01,
              "/apc/zmp, /apc/zmp_model, /apc/active and /apc/reference for the first state "
              "answered in each period of sim time [s] (0: every state)", (0.0, 10.0)),
    *scheduling_specs(),
)
STEP_P99_WARN_US = 500.0
#: Fewer steps than this in a period make no p99 to warn about (the status at the start of a
#: run holds a handful, the first with its cold caches).
STEP_P99_MIN_STEPS = 100
#: WARN when more than this fraction of a period's states (and at least STALE_WRENCH_WARN_MIN)
#: were answered without their own foot wrench: the measured ZMP lags the state.
STALE_WRENCH_WARN_FRACTION = 0.1
STALE_WRENCH_WARN_MIN = 10
#: A state at most this much older than the last one is late (dropped); further back, or back to
#: 0, is a sim reset [ns].
OUT_OF_ORDER_NS = 100_000_000
HISTORY = 4096  # step durations kept for the 1 Hz statistics (> 1 s at 1 kHz)
#: Wrenches kept by stamp for the pairing (a few steps: states are answered within a step or two).
WRENCH_RING = 16
#: Longest wait for the wrench of the first state after start-up or a time jump [s]: at start-up
#: each topic matches on its own, seconds apart on a loaded machine.
STARTUP_WRENCH_TIMEOUT = 5.0
#: Period of the executor's turn (the diagnostics timer, parameter services) [ns].
SERVICE_NS = 100_000_000
#: Longest single wait of the loop [ns] (keeps signals and shutdown responsive).
MAX_WAIT_NS = 100_000_000


def controller_specs(defaults: ControllerConfig | None = None) -> list[ParamSpec]:
    """ROS parameter specs of the controller (`controller_params.PARAMETERS`), defaults from
    ``defaults`` (None: the paper's)."""
    if defaults is None:
        return list(PARAMETERS)
    values = config_to_params(defaults)
    return [replace(spec, default=values[spec.name]) for spec in PARAMETERS]


def all_specs() -> list[ParamSpec]:
    """Every parameter of the node: the controller's, then the node's own."""
    return controller_specs() + list(NODE_PARAMETERS)


class ControllerNode(Node):
    """Message -> arrays -> ApcController.step -> messages; nothing else."""

    def __init__(self) -> None:
        super().__init__("apc_controller")
        specs = all_specs()
        values = declare_all(self, specs)
        unknown = unknown_overrides(self)
        if unknown:
            raise ApcError(unknown_message(unknown, [s.name for s in specs]))
        self._node_values = {s.name: values.pop(s.name) for s in NODE_PARAMETERS}
        self._controller = ApcController(config_from_params(values))
        config = self._controller.config
        self._joints = config.joints
        self._n = len(self._joints)
        self._ankle = config.zmp_source == "ankle_sensor"
        accept_whole_numbers(self, specs)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        # Per-step state, reset by a backwards time jump.
        self._last_stamp: int | None = None
        self._wrench = np.zeros(6)  # the newest valid wrench
        self._wrench_stamp = -1
        self._wrenches: dict[int, np.ndarray] = {}  # the last WRENCH_RING valid ones, by stamp
        self._wrench_alive = True  # hold states for their wrench (False after a wait ran out)
        # The state waiting for its wrench: (stamp, q, v), and since when [s] (monotonic).
        self._pending: tuple[int, np.ndarray, np.ndarray] | None = None
        self._pending_since = 0.0
        self._answered_stamp: int | None = None  # the stamp of the last answer
        self._explained_period: int | None = None  # stamp // explain_period of the last one
        # No state answered since start-up or the last time jump: the wrench topic may match
        # much later than the state topic, so the first wait is STARTUP_WRENCH_TIMEOUT.
        self._first_state = True
        # The status goes out at the first step of a run (the first state after 0 since start-up
        # or a time jump), not only with the 1 s timer: a short run's bag has it too.
        self._status_at_start = True
        self._answered_with_wrench = False  # the last answer used its own state's wrench
        self._fallen = False
        self._last_state_wall = time.monotonic()
        self._counts = dict(rejected_states=0, duplicate_states=0, time_jumps=0, stale_wrench=0,
                            rejected_wrench=0, falls=0, out_of_order_states=0,
                            rejected_pose=0, superseded_states=0,
                            input_reconnects=0, stale_pose=0)
        # The newest foot pose (the balance MPC needs the state's own: stale_pose otherwise).
        self._pose_stamp = -1
        self._pose_alive = True  # False after a wait for a pose ran out, until one arrives
        self._foot_position = np.zeros(3)
        self._foot_orientation = np.array([0.0, 0.0, 0.0, 1.0])
        self._reported = dict(self._counts, fallbacks=0)
        self._durations = np.zeros(HISTORY)  # [s] of each controller step (compute)
        self._answer_times = np.zeros(HISTORY)  # [s] state taken -> its command published
        self._n_durations = 0
        self._taken = 0.0  # perf_counter [s] when the state being answered was taken
        self._pending_taken = 0.0  # the same for the state waiting for its wrench

        # 1 kHz outputs are sent pre-serialized (see _answer). The last command, as sent: a
        # repeated state gets it again (what explains it is durable: a late reader has it).
        self._command_cdr = b""

        # Durable (transient local, 1 s deep): a reader that matches late (a recorder started
        # with us) still gets every answer; each state is answered once.
        fast = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._pub_cmd = self.create_publisher(JointState, "/joint_commands", fast)
        self._pub_zmp = self.create_publisher(PointStamped, "/apc/zmp", fast)
        self._pub_zmp_model = self.create_publisher(PointStamped, "/apc/zmp_model", fast)
        self._pub_active = self.create_publisher(Bool, "/apc/active", fast)
        self._pub_ref = self.create_publisher(JointState, "/apc/reference", fast)
        self._pub_polygon = self.create_publisher(
            PolygonStamped, "/apc/support_polygon", latched)
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._publish_polygon()
        self._pub_ready = self.create_publisher(Bool, "/apc/ready", latched)
        self._ready_msg = Bool(data=False)
        self._pub_ready.publish(self._ready_msg)

        wrench_topic = "/foot/ankle_wrench" if self._ankle else "/foot/wrench"
        self._wrench_topic = wrench_topic
        self._ankle_hint_logged = False
        # States and poses keep only their newest sample: a node that falls behind a realtime
        # sim acts on the current state instead of working through a backlog of old ones
        # (lockstep has one state in flight, so nothing is lost there). Wrenches and poses keep a
        # few: the wrench of a waiting state is not overwritten by the next one, and every pose
        # is checked (they are taken when a state wakes the loop).
        latest = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        few = QoSProfile(depth=WRENCH_RING, reliability=ReliabilityPolicy.RELIABLE)
        # Inputs are read straight from their CDR bytes (raw=True): no message objects.
        # In this order: when a wrench and its state are ready together, the wrench is taken
        # first (see run).
        self._inputs = Inputs(self, [
            InputSpec(WrenchStamped, wrench_topic, self._on_wrench, few),
            InputSpec(PoseStamped, "/sim/foot_pose", self._on_foot_pose, few),
            InputSpec(JointState, "/joint_states", self._on_joint_state, latest),
        ], watch=2)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        node = self._node_values
        refused = make_realtime(node["realtime_priority"], node["cpu"], node["cpu_wakeup_latency"])
        if refused:
            self.get_logger().warning(refused)
        self._warn_if_planning(config)
        self.get_logger().info(
            f"mode={config.mode} method={config.apc_method} balance={config.balance} "
            f"zmp_source={config.zmp_source} "
            f"joints={list(self._joints)}"
        )
        # A first status at start-up: the node says it is up, and the first publish of a
        # DiagnosticArray costs ~10 ms (the message's set-up; 0.2-0.3 ms after), which at the
        # first step of a realtime run left 13 states unanswered (steps 2..14 of a run).
        self._publish_diagnostics()

    # -- the loop -------------------------------------------------------------------------------

    def run(self, executor: Any) -> None:
        """Serve the inputs until the context shuts down (the node's only loop).

        The three inputs are taken through `SubscriptionWaiter` (one rcl wait set, everything
        queued taken at each wake-up, the wrench and the pose before the state), from
        `msg_tools.inputs.Inputs`, which moves them to a new DDS participant if
        ``/joint_states`` has a publisher but never delivers (``input_reconnect_after``). The
        loop wakes on a state only (the sim publishes it last), or also on a wrench (and, with
        the balance MPC, a foot pose) while a state waits for its own: one wake-up per step
        instead of three. The executor, which
        rebuilds a wait set over every entity of the node for each callback, serves only the
        diagnostics timer and the parameter services, every ``SERVICE_NS``.
        """
        inputs = self._inputs
        waiter = inputs.waiter
        wrench_sub, pose_sub, state_sub = inputs.subscriptions
        on_state, on_state_or_wrench = [state_sub], [wrench_sub, state_sub]
        on_any = [wrench_sub, pose_sub, state_sub]  # the balance MPC waits for the pose too
        ok = self.context.ok
        next_service = 0
        while ok():
            now = time.monotonic_ns()
            if now >= next_service:
                next_service = now + SERVICE_NS
                executor.spin_once(timeout_sec=0.0)
                if not inputs.heard:
                    moved = inputs.check(now * 1e-9, self._node_values["input_reconnect_after"])
                    if moved:
                        self._counts["input_reconnects"] = inputs.reconnects
                        self.get_logger().warning(moved)
                        waiter = inputs.waiter
                        wrench_sub, _, state_sub = inputs.subscriptions
                        on_state, on_state_or_wrench = [state_sub], [wrench_sub, state_sub]
                continue
            deadline = next_service
            if self._pending is not None:
                self._check_pending()
                if self._pending is not None:
                    deadline = min(deadline, self._pending_deadline_ns())
            waiter.wait(min(max(deadline - time.monotonic_ns(), 0), MAX_WAIT_NS),
                        on_state if self._pending is None
                        else on_state_or_wrench if self._controller.balance is None
                        else on_any)  # fmt: skip

    def close(self) -> None:
        """Release the spare participant of the inputs, if they were moved (`node_main`)."""
        self._inputs.close()

    def _pending_deadline_ns(self) -> int:
        """When the waiting state's wait for its wrench runs out [ns] (monotonic)."""
        timeout = self._node_values["wrench_timeout"]
        if self._first_state:
            timeout = max(timeout, STARTUP_WRENCH_TIMEOUT)
        return int((self._pending_since + timeout) * 1e9)

    # -- parameters -------------------------------------------------------------------------

    def _config_with(self, params: list[Parameter]) -> ControllerConfig:
        values = config_to_params(self._controller.config)
        for p in params:
            if p.name in values:
                values[p.name] = p.value
        return config_from_params(values)

    def _validate_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            spec = next((s for s in NODE_PARAMETERS if s.name == p.name), None)
            if spec is not None and spec.range is not None and isinstance(spec.default, float):
                low, high = spec.range
                if not (isinstance(p.value, float) and low <= p.value <= high):
                    return SetParametersResult(
                        successful=False, reason=f"{p.name}={p.value} must be in [{low}, {high}]")
        try:
            self._config_with(params)
        except (ApcError, ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, params: list[Parameter]) -> None:
        for p in params:
            if p.name in self._node_values:
                self._node_values[p.name] = p.value
        config = self._config_with(params)
        if config != self._controller.config:
            self._controller.reconfigure(config)
            self._publish_polygon()
            self.get_logger().info(f"reconfigured: mode={config.mode} method={config.apc_method}")
            self._warn_if_planning(config)

    def _warn_if_planning(self, config: ControllerConfig) -> None:
        if config.balance != "none":
            self.get_logger().warning(
                f"balance.method={config.balance}: the plan is computed in this loop, 30-80 ms "
                "per replan every 10 ms while a push is handled; run the sim in lockstep (its "
                "default): in realtime those steps are answered late. It reads the foot pose of "
                "every state: keep the sim's foot_pose_rate at 1 / time_step (its default)"
            )

    # -- callbacks --------------------------------------------------------------------------

    def _on_wrench(self, data: bytes) -> None:
        try:
            stamp, _, wrench = wrench_stamped_from_cdr(data)
        except ConversionError:
            self._counts["rejected_wrench"] += 1
            return
        if not math.isfinite(sum(wrench.tolist())):  # NaN or inf if an entry is; a tenth of np.all
            self._counts["rejected_wrench"] += 1
            return
        if stamp >= self._wrench_stamp or stamp == 0:  # the newest (0: a sim reset)
            self._wrench, self._wrench_stamp = wrench, stamp
        wrenches = self._wrenches
        wrenches[stamp] = wrench
        if len(wrenches) > WRENCH_RING:
            del wrenches[next(iter(wrenches))]  # the oldest inserted
        self._wrench_alive = True
        pending = self._pending
        if pending is not None and pending[0] == stamp and self._pose_ready(stamp):
            self._pending = None
            self._taken = self._pending_taken
            self._answer(*pending, wrench)

    def _pose_ready(self, stamp: int) -> bool:
        """The state ``stamp`` may be answered as far as the foot pose goes: only the balance
        MPC needs the state's own pose (unless the poses stopped coming: then the newest)."""
        return (self._controller.balance is None or self._pose_stamp >= stamp
                or not self._pose_alive)  # fmt: skip

    def _on_foot_pose(self, data: bytes) -> None:
        try:
            stamp, _, position, quaternion = pose_stamped_from_cdr(data)
        except ConversionError:
            self._counts["rejected_pose"] += 1
            return
        qx, qy, qz, qw = quaternion.tolist()  # plain floats: a fifth of numpy's cost here
        norm2 = qx * qx + qy * qy + qz * qz + qw * qw
        if not (math.isfinite(norm2) and abs(norm2 - 1.0) < 1e-3):  # not a rotation: no tilt
            self._counts["rejected_pose"] += 1
            return
        tilt = sole_tilt_of(qx, qy, qz, qw)
        if not self._fallen and tilt > math.radians(self._node_values["fall_tilt_deg"]):
            self._fallen = True
            self._counts["falls"] += 1
            self.get_logger().error(f"robot fell: foot tilt {math.degrees(tilt):.1f} deg; "
                                    "sending damping torques only")
            self._publish_diagnostics()  # the ERROR at once, not at the next 1 s sample
        if self._controller.balance is None:
            return  # only the balance MPC reads the pose itself
        if math.isfinite(float(position @ position)) and (stamp >= self._pose_stamp
                                                           or stamp == 0):  # fmt: skip
            self._pose_stamp = stamp
            self._foot_position[:] = position
            self._foot_orientation[:] = quaternion
            self._pose_alive = True
            pending = self._pending
            if pending is not None and pending[0] == stamp:
                wrench = self._wrenches.get(stamp)
                if wrench is not None or not self._wrench_alive:
                    self._pending = None
                    self._taken = self._pending_taken
                    self._answer(*pending, wrench)

    def _on_joint_state(self, data: bytes) -> None:
        taken = time.perf_counter()
        try:
            stamp, q, v, _ = raw_joint_state_to_arrays(data, self._joints)
        except ConversionError as exc:
            self._counts["rejected_states"] += 1
            self.get_logger().warn(f"state rejected: {exc}", throttle_duration_sec=1.0)
            return
        self._last_state_wall = time.monotonic()
        if self._last_stamp is not None:
            if stamp == self._last_stamp:
                # The sim re-sends a state until its answer arrives (e.g. before discovery has
                # matched our publisher): answer it again, without stepping the controller twice,
                # unless the first answer was computed without the wrench of state 0 and that
                # wrench is here now: then compute it afresh.
                self._counts["duplicate_states"] += 1
                if self._pending is not None:
                    return  # still waiting for its wrench: it will be answered then
                if self._answered_with_wrench or stamp not in self._wrenches or stamp != 0:
                    if self._answered_stamp == stamp:
                        # The command only: the sim repeats a state until its answer arrives;
                        # the other outputs are durable, so a late reader has them already.
                        self._pub_cmd.publish(self._command_cdr)
                    return
                self._controller.reset()
                self._reported["fallbacks"] = 0  # the core's counters restart from zero
                self._explained_period = None  # the new answer is explained again
            if stamp < self._last_stamp:
                if stamp != 0 and self._last_stamp - stamp <= OUT_OF_ORDER_NS:
                    # A late message, not a reset: its step is past, a command for it is stale.
                    self._counts["out_of_order_states"] += 1
                    return
                # Back to 0 or far back: the sim was reset or restarted; start over.
                self._counts["time_jumps"] += 1
                self._controller.reset()
                self._reported["fallbacks"] = 0  # the core's counters restart from zero
                self._explained_period = None
                self._fallen = False
                self._pending = None
                self._first_state = True
                self._status_at_start = True
        self._last_stamp = stamp
        wrench = self._wrenches.get(stamp)
        if (wrench is not None or not self._wrench_alive) and self._pose_ready(stamp):
            if self._pending is not None:
                self._counts["superseded_states"] += 1
                self._pending = None
            self._taken = taken
            self._answer(stamp, q, v, wrench)
            return
        # Its wrench (or, for the balance MPC, its foot pose) is still on the way: hold it (the
        # newest state replaces an older one).
        if self._pending is None:
            self._pending_since = self._last_state_wall
        else:
            self._counts["superseded_states"] += 1
        self._pending = (stamp, q, v)
        self._pending_taken = taken

    def _check_pending(self) -> None:
        """Answer a state whose wrench (or foot pose, for the balance MPC) did not come within
        ``wrench_timeout`` (counted as stale), and stop holding states for the missing input
        until it arrives again."""
        if self._pending is None or time.monotonic_ns() < self._pending_deadline_ns():
            return
        pending, self._pending = self._pending, None
        wrench = self._wrenches.get(pending[0])
        if wrench is None:
            self._wrench_alive = False
        if not self._pose_ready(pending[0]):
            self._pose_alive = False
        self._taken = self._pending_taken
        self._answer(*pending, wrench)

    def _answer(self, stamp: int, q: np.ndarray, v: np.ndarray, wrench: np.ndarray | None) -> None:
        """Step the controller on a state and publish the answer; ``wrench`` is the state's own
        foot wrench, or None: then the newest one (counted as stale)."""
        if (wrench is not None) != self._answered_with_wrench:  # rare: published on change
            self._answered_with_wrench = self._ready_msg.data = wrench is not None
            self._pub_ready.publish(self._ready_msg)
        self._first_state = False
        if wrench is None:
            self._counts["stale_wrench"] += 1
            wrench = self._wrench
        if self._controller.balance is None:
            state = RobotState(time=stamp * 1e-9, q=q, v=v, foot_wrench=wrench,
                               ankle_wrench=wrench if self._ankle else None)
        else:
            if self._pose_stamp != stamp:
                self._counts["stale_pose"] += 1
            state = RobotState(stamp * 1e-9, q, v, wrench, wrench if self._ankle else None,
                               self._foot_position, self._foot_orientation)
        started = time.perf_counter()
        cmd = self._controller.step(state)
        self._durations[self._n_durations % HISTORY] = time.perf_counter() - started
        tau = cmd.tau
        if self._fallen:
            limits = np.asarray(self._controller.config.effort_limits)
            tau = np.clip(-self._node_values["fall_damping"] * v, -limits, limits)
        # Pre-serialized (msg_tools.conversions *_cdr): a third of the cost of message objects.
        # The command first, on its own: what explains it is built and sent after.
        self._command_cdr = joint_state_cdr(stamp, self._joints, None, None, tau)
        self._pub_cmd.publish(self._command_cdr)
        self._answer_times[self._n_durations % HISTORY] = time.perf_counter() - self._taken
        self._n_durations += 1
        self._answered_stamp = stamp
        if self._status_at_start and stamp > 0:  # once per run: not a per-step cost
            self._status_at_start = False
            self._publish_diagnostics()
        period = round(self._node_values["explain_period"] * 1e9)
        if period:
            if stamp // period == self._explained_period:
                return
            self._explained_period = stamp // period
        self._pub_zmp.publish(point_stamped_cdr(stamp, "sole", cmd.zmp_measured))
        self._pub_zmp_model.publish(point_stamped_cdr(stamp, "sole", cmd.zmp_model))
        self._pub_active.publish(bool_cdr(cmd.projection_active))
        self._pub_ref.publish(joint_state_cdr(stamp, self._joints, cmd.q_ref, cmd.v_ref))

    # -- reporting --------------------------------------------------------------------------

    def _publish_polygon(self) -> None:
        stamp = stamp_to_ns(self.get_clock().now().to_msg())
        self._pub_polygon.publish(
            vertices_to_polygon("sole", self._controller.polygon.vertices, stamp))

    def _publish_diagnostics(self) -> None:
        c = self._controller.counters
        counts = dict(self._counts, fallbacks=c.fallbacks)
        news = {k: counts[k] - self._reported[k] for k in counts}
        self._reported = counts
        n = min(self._n_durations, HISTORY)
        steps_us = self._durations[:n] * 1e6 if n else np.zeros(1)
        answers_us = self._answer_times[:n] * 1e6 if n else np.zeros(1)
        p50, p99 = np.percentile(steps_us, [50, 99])
        answer_p50, answer_p99 = np.percentile(answers_us, [50, 99])
        self._n_durations = 0
        silent = time.monotonic() - self._last_state_wall
        # Every reason is listed (most severe first), so one fault does not hide another.
        warnings = []
        if self._fallen:
            warnings.append("fallen: damping only")
        if silent > self._node_values["state_timeout"]:
            warnings.append(f"no state for {silent:.1f} s")
        if any(news[k] > 0 for k in ("fallbacks", "rejected_states", "rejected_wrench",
                                     "rejected_pose")):
            warnings.append("fallbacks or rejected inputs")
        stale = news["stale_wrench"]
        if stale >= STALE_WRENCH_WARN_MIN and stale > STALE_WRENCH_WARN_FRACTION * n:
            warnings.append(f"foot wrench stale on {stale} of {n} states")
            if self._ankle and self.count_publishers(self._wrench_topic) == 0:
                # The sim publishes the ankle sensor only when asked: say how, once in the log.
                hint = (f"nothing publishes {self._wrench_topic} (zmp_source ankle_sensor): "
                        "start apc_sim with publish_ankle_wrench:=true")
                warnings.append(hint)
                if not self._ankle_hint_logged:
                    self._ankle_hint_logged = True
                    self.get_logger().warning(hint)
        if news["input_reconnects"]:
            warnings.append("inputs moved to a new DDS participant (deaf after a restart)")
        if n >= STEP_P99_MIN_STEPS and p99 > STEP_P99_WARN_US:
            warnings.append(f"step p99 {p99:.0f} us")
        level = (DiagnosticStatus.ERROR if self._fallen
                 else DiagnosticStatus.WARN if warnings else DiagnosticStatus.OK)
        message = "; ".join(warnings) or "ok"
        values = {
            "mode": self._controller.mode,
            "method": self._controller.config.apc_method,
            "steps": c.steps,
            "activations": c.activations,
            "saturations": c.saturations,
            "fallbacks": c.fallbacks,
            "last_fallback": c.last_fallback,
            "low_normal_force": c.low_normal_force,
            "degenerate_projections": c.degenerate_projections,
            FALLEN: self._fallen,
            # The last state was answered with its own foot wrench (the bringup waits for this).
            WRENCH_READY: self._answered_with_wrench,
            # The controller's step alone (compute), and state taken -> command published
            # (conversions, the wait for a late wrench, the step, serialization, the publish).
            "step_p50_us": f"{p50:.1f}",
            "step_p99_us": f"{p99:.1f}",
            "answer_p50_us": f"{answer_p50:.1f}",
            "answer_p99_us": f"{answer_p99:.1f}",
            "steps_last_period": n,
            **self._counts,
        }
        status = DiagnosticStatus(level=level, name=CONTROLLER_STATUS, message=message,
                                  hardware_id="apc_leg",
                                  values=[KeyValue(key=k, value=diagnostic_value(v))
                                          for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(array)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``apc_controller``: 0 on a clean shutdown, 2 on invalid parameters."""
    return node_main(
        "apc_controller",
        lambda: format_help("apc_controller", __doc__.split("\n\n")[0], all_specs()),
        ControllerNode, args, config_errors=(ApcError,),
    )  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
