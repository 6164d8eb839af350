"""``apc_disturbance``: pushes the simulated robot (node name ``disturbance``).

A push is a constant force [N] in world axes on a link (any link of the URDF; the paper's point A
is ``trunk``, point B ``waist``), applied at the link origin plus an optional offset in the link
frame [m], over ``[start, start + duration)`` of sim time, on exact steps (docs/DESIGN.md). The
node checks every request, then sends it to the simulator as JSON on ``/sim/push`` (std_msgs/
String); the simulator checks it again and publishes what it applies on ``/sim/applied_wrench``.

Interface:

- ``~/push`` (std_srvs/Trigger): push with the ``push.*`` parameters, starting at the current sim
  time (last ``/clock``) plus ``max(push.delay, one step)``. The response says what and from which
  sim time, or ``success: false`` and why. On a full ROS install::

      ros2 param set /disturbance push.force "[0.0, 4.0, 0.0]"
      ros2 service call /disturbance/push std_srvs/srv/Trigger

  (``apc_push`` does both in one command, atomically.)
- ``~/cancel`` (std_srvs/Trigger): the simulator drops pending pushes and ends running ones.
- A timed schedule from parameters, ros2_controllers-style (read-only)::

      schedule:
        names: [dist1, dist2]
        dist1: {link: trunk, force: [2.0, 0.0, 0.0], offset: [0.0, 0.0, 0.0],
                start: 2.5, duration: 0.125}

  (``link``, ``force``, ``start`` required; ``offset`` defaults to zero, ``duration`` to
  0.125 s). The whole schedule is sent as soon as a simulator is seen (a ``/clock`` and a
  subscriber on ``/sim/push``), ahead of time, so that lockstep reruns are bit-identical; it is
  sent again when sim time jumps back (``/sim/reset`` or a restarted simulator). Entries whose
  start has passed by then are skipped with a warning (start the simulator paused, as
  ``apc_bringup`` does, so that none are). An invalid schedule stops the node at start-up.
- ``/diagnostics`` at 1 Hz (wall clock), status ``disturbance: pushes``: pushes sent and refused,
  schedule entries sent and skipped. WARN when no simulator is running or when a request was
  refused or a schedule entry skipped in the last second; OK otherwise.

Delivery: every request carries an id, and the simulator lists the ids it accepted on
``/sim/accepted_pushes`` (transient local). A request not listed there within 0.25 s is sent
again (the simulator takes a repeat as the same request) until its start step comes; one not
acknowledged within 0.25 s whose start has passed is counted and WARNs (a "push now", one step
ahead, is judged 0.25 s after it is sent, not at its start: its acknowledgement cannot come
back within a step of a realtime sim). A request can be lost at start-up even once this
node's writer reports the match: the simulator's reader may not have matched it yet.

Refused, with the reason, changing nothing: an unknown link (the list comes from
``/robot_description``, or the ``urdf_path`` file until it arrives), a non-finite force or one whose
norm exceeds ``max_force``, a malformed offset, ``duration <= 0``, a negative ``push.delay`` (a
start in the past), no simulator running (no ``/clock`` within ``sim_timeout`` [s] of wall time, or
the node publishing ``/clock`` not subscribed to ``/sim/push`` or not yet matched with this node's
publisher: a recorder's subscription does not count), and an overlap.

Overlap policy (PushSchedule's): two pushes on the same link may not share a step; the later
request is refused and names the step window it collides with. Pushes on different links
superpose. The node checks overlaps against what it has sent since the last sim reset (another
client's pushes are checked by the simulator, which drops the colliding one and counts it).

Parameters: ``push.link``, ``push.force`` [N], ``push.offset`` [m], ``push.duration`` [s],
``push.delay`` [s], ``max_force`` [N], ``time_step`` [s] (the simulator's ``dt``), ``urdf_path``,
``sim_timeout`` [s], ``schedule.*``. The node reads the newest ``/clock`` itself every 10 ms
(`msg_tools.waiter.ClockReader`, no callback per step); it needs no ``use_sim_time``, which
would run a callback for every ``/clock`` message.
"""

from __future__ import annotations

import json
import math
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from std_srvs.srv import Trigger

from msg_tools.diagnostics import DISTURBANCE_STATUS, diagnostic_value
from msg_tools.errors import ConfigError
from msg_tools.params import (
    DOUBLE,
    DOUBLE_ARRAY,
    STRING,
    ParamSpec,
    check_number,
    check_vector,
    format_help,
)
from msg_tools.paths import default_urdf
from msg_tools.ros_params import (
    accept_whole_numbers,
    declare_all,
    unknown_message,
    unknown_overrides,
)
from msg_tools.spin import node_main, spin
from msg_tools.waiter import ClockReader

from .push import (
    SCHEDULE_FIELDS,
    Push,
    PushRejectedError,
    PushSchedule,
    accepted_from_json,
    push_to_json,
    pushes_from_schedule,
)

NS_PER_S = 1_000_000_000

SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("push.link", "trunk", "link pushed by ~/push (any URDF link; paper: trunk, waist)"),
    ParamSpec("push.force", (2.0, 0.0, 0.0), "[N] force of ~/push, world axes (3 values)"),
    ParamSpec("push.offset", (0.0, 0.0, 0.0), "[m] application point in the link frame"),
    ParamSpec("push.duration", 0.125, "[s] duration of ~/push, > 0", range=(1e-6, 3600.0)),
    ParamSpec(
        "push.delay",
        0.0,
        "[s] ~/push starts this long after the current sim time (at least one step)",
        range=(0.0, 3600.0),
    ),
    ParamSpec("max_force", 10.0, "[N] largest accepted force norm", range=(1e-3, 1e4)),
    ParamSpec(
        "time_step", 0.001, "[s] simulator step dt (push windows round to it)", (1e-5, 0.01), True
    ),
    ParamSpec("urdf_path", "", "link names until /robot_description arrives; '' = package URDF"),
    ParamSpec(
        "sim_timeout",
        1.0,
        "[s] wall time without /clock after which no simulator is running",
        range=(1e-3, 3600.0),
    ),
    ParamSpec(
        "schedule.names",
        (),
        "names of the timed pushes; each has schedule.<name>.link/force/offset/start/duration",
        read_only=True,
        type_=Parameter.Type.STRING_ARRAY.value,
    ),
)


def schedule_specs(name: str) -> list[ParamSpec]:
    """The read-only ``schedule.<name>.*`` parameters of one timed push (no defaults: an
    entry left out is None, and Push's default applies to ``offset`` and ``duration``)."""
    prefix = f"schedule.{name}."
    return [
        ParamSpec(prefix + "link", None, "link pushed (required)", read_only=True, type_=STRING),
        ParamSpec(prefix + "force", None, "[N] force, world axes, 3 values (required)",
                  read_only=True, type_=DOUBLE_ARRAY),
        ParamSpec(prefix + "offset", None, "[m] application point in the link frame (default 0)",
                  read_only=True, type_=DOUBLE_ARRAY),
        ParamSpec(prefix + "start", None, "[s] sim time of the first step (required)",
                  read_only=True, type_=DOUBLE),
        ParamSpec(prefix + "duration", None, "[s] duration (default 0.125)", read_only=True,
                  type_=DOUBLE),
    ]


#: Period of reading the newest /clock [s] (wall clock), to notice a reset simulator; the
#: services, the schedule and the re-sending read it again when they need "now". Each wake-up
#: of this node's executor costs about 1 ms of CPU on the 2-core VM of the README: at 0.01 s
#: the node used 112 µs of CPU per ms doing nothing else.
CLOCK_POLL_S = 0.1
#: A push not acknowledged on /sim/accepted_pushes after this long is sent again [s].
RESEND_PERIOD = 0.25
#: Checks of the schedule sending while a simulator is awaited [ns] (wall clock).
_SCHEDULE_CHECK_NS = 10_000_000


def urdf_links(text: str) -> tuple[str, ...]:
    """Link names of a URDF document, in file order.

    Raises:
        ConfigError: not XML or no links.
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ConfigError(f"robot description is not XML: {exc}") from exc
    links = tuple(link.get("name", "") for link in root.iter("link") if link.get("name"))
    if not links:
        raise ConfigError("robot description has no <link name=...>")
    return links


@dataclass
class Counters:
    """Cumulative counts since start-up."""

    sent: int = 0  #: pushes sent (service and schedule)
    refused: int = 0  #: service requests refused
    cancels: int = 0
    schedule_sent: int = 0
    schedule_skipped: int = 0  #: schedule entries whose start had passed
    sim_restarts: int = 0  #: sim time jumped back
    resent: int = 0  #: requests sent again (not acknowledged on /sim/accepted_pushes in time)
    unacknowledged: int = 0  #: pushes given up on: not acknowledged in time, start passed

    def copy(self) -> Counters:
        return replace(self)


class DisturbanceNode(Node):
    """The disturbance node: checks push requests and sends them to the simulator."""

    def __init__(self) -> None:
        super().__init__("disturbance")
        self._values = declare_all(self, SPECS)
        self._dt = self._values["time_step"]
        self._dt_ns = round(self._dt * NS_PER_S)
        urdf_path = self._values["urdf_path"] or str(default_urdf())
        try:
            with open(urdf_path) as f:
                self._links = urdf_links(f.read())
        except OSError as exc:
            raise ConfigError(f"urdf_path='{urdf_path}': {exc}") from exc
        self._links_from = urdf_path
        names = self._values["schedule.names"]
        if len(set(names)) != len(names):
            raise ConfigError(f"schedule.names={list(names)} has duplicates")
        specs = list(SPECS) + [spec for name in names for spec in schedule_specs(name)]
        self._values.update(declare_all(self, specs[len(SPECS):]))
        unknown = unknown_overrides(self)
        if unknown:
            raise ConfigError(unknown_message(unknown, [s.name for s in specs]))
        self._schedule = self._build_schedule(names)
        reason = self._check_values(self._values)
        if reason:
            raise ConfigError(reason)
        self._sent = PushSchedule(dt=self._dt)  # what this node sent since the last sim reset
        self._next_id = 1
        self._counters = Counters()
        self._window = self._counters.copy()
        self._clock_ns = -1  # last sim time seen [ns], -1 before any /clock
        self._clock_wall_ns = 0
        self._schedule_pending = True
        self._next_schedule_check_ns = 0
        self._last_push = ""
        # Sent and not yet listed on /sim/accepted_pushes: id -> (push, wall time sent [ns]).
        self._unacked: dict[int, tuple[Push, int]] = {}

        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self._pub = self.create_publisher(String, "/sim/push", reliable)
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # /clock comes every sim step: read the newest every CLOCK_POLL_S, no callback per step.
        self._clock_reader = ClockReader(self.context, "disturbance_clock")
        self.create_subscription(String, "/robot_description", self._on_description, latched)
        self.create_subscription(String, "/sim/accepted_pushes", self._on_accepted, latched)
        self.create_service(Trigger, "~/push", self._on_push)
        self.create_service(Trigger, "~/cancel", self._on_cancel)
        accept_whole_numbers(self, SPECS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(CLOCK_POLL_S, self._tick, clock=steady)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        self.create_timer(RESEND_PERIOD, self._resend_unacked, clock=steady)
        self._last_diag_ns = time.monotonic_ns()
        self.get_logger().info(
            f"ready: {len(self._schedule)} scheduled pushes, links {list(self._links)}"
        )

    # -- parameters ------------------------------------------------------------------------------

    def _build_schedule(self, names: list[str]) -> list[tuple[str, Push]]:
        """The pushes of the declared ``schedule.<name>.*`` (ConfigError with the reason)."""
        params = {"schedule.names": names}
        params.update({key: self._values[key] for name in names for field in SCHEDULE_FIELDS
                       if (key := f"schedule.{name}.{field}") in self._values})
        pushes = pushes_from_schedule(params, check=self._check_push)
        overlaps = PushSchedule(dt=self._dt)
        for name, push in zip(names, pushes, strict=True):
            try:
                overlaps.add(push)
            except PushRejectedError as exc:
                raise ConfigError(f"schedule.{name}: {exc}") from exc
        return list(zip(names, pushes, strict=True))

    def _check_values(self, values: dict[str, Any]) -> str:
        """'' if the push.* and limit parameters are valid together, else the reason."""
        reason = (
            check_vector("push.force", values["push.force"])
            or check_vector("push.offset", values["push.offset"])
            or check_number("push.duration", values["push.duration"], 0.0, 3600.0, low_open=True)
            or check_number("max_force", values["max_force"], 0.0, 1e4, low_open=True)
            or check_number("sim_timeout", values["sim_timeout"], 0.0, 3600.0, low_open=True)
        )
        if reason:
            return reason
        delay = values["push.delay"]
        if not (isinstance(delay, (int, float)) and math.isfinite(delay) and delay >= 0.0):
            return f"push.delay={delay} s would start the push in the past: must be >= 0"
        if values["push.link"] not in self._links:
            return f"unknown link '{values['push.link']}'; valid links: {', '.join(self._links)}"
        norm = math.sqrt(sum(float(x) ** 2 for x in values["push.force"]))
        if norm > values["max_force"]:
            return f"push.force norm {norm:.6g} N exceeds max_force={values['max_force']:.6g} N"
        return ""

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        values = dict(self._values)
        for param in params:
            values[param.name] = param.value
        reason = self._check_values(values)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        self._values = values
        return SetParametersResult(successful=True)

    def destroy_node(self) -> None:
        self._clock_reader.close()
        super().destroy_node()

    # -- the simulator ---------------------------------------------------------------------------

    def _tick(self) -> None:
        """The newest sim time, and the schedule sent once a simulator can take it."""
        self._read_clock()
        self._maybe_send_schedule()

    def _read_clock(self) -> None:
        t = self._clock_reader.poll()
        if t is None:
            return
        if t < self._clock_ns:  # reset or restarted simulator: its pushes are gone
            self._sent.clear()
            self._unacked.clear()
            self._schedule_pending = True
            self._counters.sim_restarts += 1
        self._clock_ns = t
        self._clock_wall_ns = time.monotonic_ns()
        if self._schedule_pending:
            self._maybe_send_schedule()

    def _on_description(self, msg: String) -> None:
        try:
            self._links = urdf_links(msg.data)
            self._links_from = "/robot_description"
        except ConfigError as exc:
            self.get_logger().warning(f"ignoring /robot_description: {exc}")

    def _on_accepted(self, msg: String) -> None:
        try:
            accepted = accepted_from_json(msg.data)
        except PushRejectedError as exc:
            self.get_logger().warning(f"ignoring /sim/accepted_pushes: {exc.reason}")
            return
        for push_id, start_step in accepted:
            entry = self._unacked.get(push_id)
            if entry is not None and entry[0].start_step(self._dt) == start_step:
                del self._unacked[push_id]

    def _resend_unacked(self) -> None:
        """Send again what the simulator has not acknowledged within RESEND_PERIOD, while it
        can still start on time (a request can be lost at a late match, see apc_sim); give up,
        with a WARN, on one whose start has passed.

        Only requests sent RESEND_PERIOD ago or more are judged: a "push now" starts one step
        after it is sent, so in realtime its start passes before any acknowledgement can come
        back, and judging it at once made this WARN for an acknowledgement on its way (3 of
        299 pushes in a 10 min soak, all acknowledged and applied)."""
        if not self._unacked:
            return
        self._read_clock()
        now = time.monotonic_ns()
        current = self._clock_ns // self._dt_ns
        for push_id, (push, sent_ns) in list(self._unacked.items()):
            if now - sent_ns < RESEND_PERIOD * NS_PER_S:
                continue  # its acknowledgement may be on its way
            if push.start_step(self._dt) <= current:
                del self._unacked[push_id]  # too late to start on time; the sim would move it
                self._counters.unacknowledged += 1
                self.get_logger().warning(
                    f"push {push_id} on '{push.link}' at {push.start:g} s was not acknowledged "
                    f"by the simulator within {RESEND_PERIOD:g} s, and its start has passed")
            else:
                self._pub.publish(String(data=push_to_json(push_id, push)))
                self._unacked[push_id] = (push, now)
                self._counters.resent += 1

    def _sim_problem(self) -> str:
        """'' if a simulator is running, else why not."""
        self._read_clock()
        if self._clock_ns < 0:
            return "no simulator running: no /clock received yet"
        age = (time.monotonic_ns() - self._clock_wall_ns) * 1e-9
        if age > self._values["sim_timeout"]:
            return f"no simulator running: no /clock for {age:.1f} s"
        # The simulator is the node that publishes /clock and subscribes /sim/push (a recorder
        # may subscribe too). Discovered is not yet matched: until our writer is matched with
        # every discovered reader, a push sent now could miss the simulator.
        readers = self.get_subscriptions_info_by_topic("/sim/push")
        clocks = {
            (i.node_namespace, i.node_name) for i in self.get_publishers_info_by_topic("/clock")
        }
        if not any((i.node_namespace, i.node_name) in clocks for i in readers):
            return "no simulator running: no /clock publisher subscribes to /sim/push"
        if self._pub.get_subscription_count() < len(readers):
            return "no simulator running: /sim/push not matched with the simulator yet"
        return ""

    def _maybe_send_schedule(self) -> None:
        now = time.monotonic_ns()
        if not self._schedule_pending or now < self._next_schedule_check_ns:
            return
        self._next_schedule_check_ns = now + _SCHEDULE_CHECK_NS
        if self._sim_problem():
            return
        self._schedule_pending = False
        earliest = self._clock_ns // self._dt_ns + 1
        sent = []
        for name, push in self._schedule:
            try:
                self._send(push, earliest)
            except PushRejectedError as exc:
                self._counters.schedule_skipped += 1
                self.get_logger().warning(f"scheduled push '{name}' skipped: {exc.reason}")
                continue
            self._counters.schedule_sent += 1
            sent.append(f"{name} at {push.start:g} s")
        if self._schedule:
            self.get_logger().info(
                f"sent {len(sent)} of {len(self._schedule)} scheduled pushes at sim time "
                f"{self._clock_ns * 1e-9:.3f} s: {', '.join(sent) or 'none'}"
            )

    def _check_push(self, push: Push) -> None:
        """Link and force limit (PushRejectedError with the reason)."""
        if push.link not in self._links:
            raise PushRejectedError(
                f"unknown link '{push.link}'; valid links: {', '.join(self._links)}"
            )
        if push.magnitude > self._values["max_force"]:
            raise PushRejectedError(
                f"force norm {push.magnitude:.6g} N exceeds max_force="
                f"{self._values['max_force']:.6g} N"
            )

    def _send(self, push: Push, earliest_step: int) -> None:
        """Check ``push`` (link, force, start, overlap) and send it to the simulator."""
        self._check_push(push)
        self._sent.add(push, now_step=earliest_step)
        self._pub.publish(String(data=push_to_json(self._next_id, push)))
        self._unacked[self._next_id] = (push, time.monotonic_ns())
        self._next_id += 1
        self._counters.sent += 1

    # -- services --------------------------------------------------------------------------------

    def _on_push(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        v = self._values
        problem = self._sim_problem()
        if not problem:
            now_step = self._clock_ns // self._dt_ns
            start_step = now_step + max(1, round(v["push.delay"] / self._dt))
            try:
                push = Push(
                    link=v["push.link"],
                    force=tuple(v["push.force"]),
                    offset=tuple(v["push.offset"]),
                    start=start_step * self._dt,
                    duration=v["push.duration"],
                )
                self._send(push, now_step + 1)
            except PushRejectedError as exc:
                problem = exc.reason
        if problem:
            self._counters.refused += 1
            response.success = False
            response.message = f"push refused: {problem}"
            return response
        start, end = self._sent.window(push)
        response.success = True
        response.message = (
            f"pushing '{push.link}' with {list(push.force)} N (world axes) at offset "
            f"{list(push.offset)} m for {(end - start) * self._dt:g} s: steps [{start}, {end}), "
            f"from sim time {start * self._dt:.3f} s (now {now_step * self._dt:.3f} s)"
        )
        self._last_push = response.message
        return response

    def _on_cancel(self, request: Trigger.Request, response: Trigger.Response) -> Any:
        problem = self._sim_problem()
        if problem:
            self._counters.refused += 1
            response.success = False
            response.message = f"cancel refused: {problem}"
            return response
        self._pub.publish(String(data=json.dumps({"cancel": True})))
        self._unacked.clear()  # a pending push the sim never got is cancelled all the same
        now_step = self._clock_ns // self._dt_ns
        removed = self._sent.cancel(now_step + 1)
        self._counters.cancels += 1
        response.success = True
        response.message = (
            f"cancel sent at sim time {now_step * self._dt:.3f} s: the simulator drops pending "
            f"pushes and ends running ones ({removed} of this node's)"
        )
        return response

    # -- diagnostics -----------------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        c, w = self._counters, self._window
        problem = self._sim_problem()
        warnings = [problem] if problem else []
        if c.refused > w.refused:
            warnings.append(f"{c.refused - w.refused} requests refused")
        if c.schedule_skipped > w.schedule_skipped:
            warnings.append(f"{c.schedule_skipped - w.schedule_skipped} scheduled pushes skipped")
        if c.unacknowledged > w.unacknowledged:
            warnings.append(f"{c.unacknowledged - w.unacknowledged} pushes not acknowledged by "
                            "the simulator in time")
        values = {
            "sim_running": not problem,
            "sim_time [s]": f"{max(self._clock_ns, 0) * 1e-9:.3f}",
            "pushes_sent": c.sent,
            "requests_refused": c.refused,
            "cancels": c.cancels,
            "schedule_total": len(self._schedule),
            "schedule_sent": c.schedule_sent,
            "schedule_skipped": c.schedule_skipped,
            "sim_restarts": c.sim_restarts,
            "pushes_resent": c.resent,
            "pushes_unacknowledged": c.unacknowledged,
            "pushes_awaiting_ack": len(self._unacked),
            "links_from": self._links_from,
            "last_push": self._last_push,
        }
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if warnings else DiagnosticStatus.OK,
            name=DISTURBANCE_STATUS,
            message="; ".join(warnings) or "ok",
            hardware_id="apc_leg",
            values=[KeyValue(key=k, value=diagnostic_value(v)) for k, v in values.items()],
        )
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(array)
        self._window = c.copy()


def _help() -> str:
    notes = "Each name of schedule.names has its own entries:"
    for spec in schedule_specs("<name>"):
        notes += f"\n  {spec.name} ({spec.type_name()}) read-only: {spec.description}"
    return format_help("apc_disturbance", __doc__.split("\n\n")[0], SPECS, notes)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``apc_disturbance``: 0 on a clean shutdown, 2 on invalid parameters."""
    return node_main(
        "apc_disturbance", _help, DisturbanceNode, args,
        loop=lambda node: spin(node, SingleThreadedExecutor(context=node.context)),
        config_errors=(ConfigError,),
    )  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
