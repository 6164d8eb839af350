"""apc_record: record topics into a rosbag2 bag (metadata.yaml + MCAP), node name ``recorder``.

    apc_record [-o DIR] [--topics T [T ...] | --all] [--duration S] [--flush-interval S]
               [--queue-depth N] [--take-period S] [--compression zstd|lz4|none]
               [--ros-args ...]
    apc_record --reindex DIR

The messages are taken raw (``raw=True``: the CDR bytes as the publisher sent them) and written
with their receive time as log time, as rosbag2 does. ``--topics`` takes names, or
``name:pkg/msg/Type`` for a type the recorder does not know; the default is every topic of the
package's interface (docs/DESIGN.md). Known types are subscribed at start, before any publisher
exists, so a run started after the recorder loses nothing from its first message; other topics are
subscribed once discovery reports their type, with the QoS their publishers offer.

Durability: the package's per-step streams are published transient local (docs/DESIGN.md) and
read so: a recorder whose readers match late (each topic matches on its own) still gets every
message from the first one. A topic whose publisher offers only volatile is read volatile, as
rosbag2 adapts to what publishers offer. Once per stamp: on the per-step streams
(`ONCE_PER_STAMP`), a message with the stamp of the last one written on its topic is a repeat
(the simulator repeats state 0 until it steps, the controller its answer) and is not written, so
a bag holds each step once (``repeats_skipped`` on /diagnostics).

Loss: reliable subscriptions with deep queues (``--queue-depth``, 10000 by default: 10 s at
1 kHz); every ``--take-period`` (10 ms by default) the loop takes everything queued on every
topic, so one wake-up handles ten steps of every 1 kHz topic (each message keeps the time the
middleware received it). Gaps in the publishers' sequence numbers
are counted and shown on /diagnostics (``lost_estimate``; only on topics with one publisher,
i.e. whose sequence numbers never go back).

Stopping: SIGINT and SIGTERM stop the loop, the queued messages are drained, the bag is closed
(``metadata.yaml`` written) and the per-topic counts printed. SIGKILL: the open chunk is flushed
to the file every ``--flush-interval`` (0.5 s), so everything up to the last flush stays readable
(`msg_tools.bag.BagReader` reads it as is; ``--reindex DIR`` makes it a complete bag).
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from std_msgs.msg import String

from msg_tools.bag import BagError, BagWriter, qos_profile_dict, reindex
from msg_tools.dds import use_package_profile
from msg_tools.diagnostics import RECORDER_STATUS, count_key
from msg_tools.params import help_requested
from msg_tools.recorder_counts import TOPIC as COUNTS_TOPIC
from msg_tools.recorder_counts import counts_to_json

NODE_NAME = "recorder"
#: At shutdown, drain until nothing arrived for this long [s], at most DRAIN_LIMIT_S [s].
DRAIN_QUIET_S = 0.1
DRAIN_LIMIT_S = 1.0
#: Period of the executor's turn (timers, QoS events, parameter services) [ns].
SERVICE_NS = 20_000_000
#: Default period of the take loop [s]: what arrived in it is taken at once (`Recorder.run`).
TAKE_PERIOD_S = 0.01

# The package's interface (docs/DESIGN.md): topic -> (type, durability its publishers offer):
# LATCHED = transient local, one message; STREAM = transient local, 1 s deep (a late reader is
# served what it missed); VOLATILE otherwise.
VOLATILE, LATCHED, STREAM = "volatile", "latched", "stream"
PACKAGE_TOPICS: dict[str, tuple[str, str]] = {
    "/clock": ("rosgraph_msgs/msg/Clock", STREAM),
    "/joint_states": ("sensor_msgs/msg/JointState", STREAM),
    "/foot/wrench": ("geometry_msgs/msg/WrenchStamped", STREAM),
    "/foot/ankle_wrench": ("geometry_msgs/msg/WrenchStamped", STREAM),
    "/sim/foot_pose": ("geometry_msgs/msg/PoseStamped", STREAM),
    "/sim/applied_wrench": ("geometry_msgs/msg/WrenchStamped", STREAM),
    "/robot_description": ("std_msgs/msg/String", LATCHED),
    "/joint_commands": ("sensor_msgs/msg/JointState", STREAM),
    "/effort_controller/commands": ("std_msgs/msg/Float64MultiArray", VOLATILE),
    "/sim/push": ("std_msgs/msg/String", VOLATILE),
    "/sim/accepted_pushes": ("std_msgs/msg/String", LATCHED),
    "/sim/fall": ("std_msgs/msg/Header", LATCHED),
    "/apc/zmp": ("geometry_msgs/msg/PointStamped", STREAM),
    "/apc/zmp_model": ("geometry_msgs/msg/PointStamped", STREAM),
    "/apc/active": ("std_msgs/msg/Bool", STREAM),
    "/apc/reference": ("sensor_msgs/msg/JointState", STREAM),
    "/apc/support_polygon": ("geometry_msgs/msg/PolygonStamped", LATCHED),
    "/apc/ready": ("std_msgs/msg/Bool", LATCHED),
    "/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", VOLATILE),
}
#: Per-step streams of one publisher whose messages start with their stamp (a header or a Time):
#: a message with the stamp of the last one written on its topic is a repeat (apc_sim repeats
#: state 0 until it steps, the controller its answer to it) and is not written again.
ONCE_PER_STAMP = frozenset({
    "/clock", "/joint_states", "/foot/wrench", "/foot/ankle_wrench", "/sim/foot_pose",
    "/sim/applied_wrench", "/joint_commands", "/apc/zmp", "/apc/zmp_model", "/apc/reference",
})
# Never recorded with --all (rosbag2 leaves them out too unless asked).
_SKIPPED_WITH_ALL = {"/rosout", "/parameter_events"}


@dataclass(frozen=True)
class TopicSpec:
    """A topic to record: name, type (None: from discovery), durability from the contract
    (`VOLATILE`, `LATCHED` or `STREAM`)."""

    name: str
    msgtype: str | None = None
    durability: str = VOLATILE


def parse_topics(names: Sequence[str]) -> list[TopicSpec]:
    """``["/a", "b:std_msgs/msg/String"]`` -> specs; package topics get their contract type.

    Raises:
        ValueError: an empty name or a malformed type.
    """
    specs: list[TopicSpec] = []
    for item in names:
        name, _, msgtype = item.partition(":")
        name = name.strip()
        if not name:
            raise ValueError(f"empty topic name in '{item}'")
        if not name.startswith("/"):
            name = "/" + name
        if msgtype and len(msgtype.split("/")) != 3:
            raise ValueError(f"type '{msgtype}' of {name} must be pkg/msg/Type")
        known_type, durability = PACKAGE_TOPICS.get(name, (None, VOLATILE))
        specs.append(TopicSpec(name, msgtype or known_type, durability))
    return specs


def message_class(msgtype: str) -> type:
    """``pkg/msg/Type`` -> the Python message class (rosidl_runtime_py is not available here).

    Raises:
        ValueError: the package or type is not installed.
    """
    pkg, kind, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"message type {msgtype} is not installed: {exc}") from exc


def _qos_dict(qos: QoSProfile) -> dict[str, Any]:
    def duration(d: Any) -> dict[str, int]:
        sec, nsec = divmod(int(d.nanoseconds), 1_000_000_000)
        if d.nanoseconds >= 9223372036854775807 or d.nanoseconds == 0:
            return {"sec": 9223372036, "nsec": 854775807}
        return {"sec": sec, "nsec": nsec}

    history = {HistoryPolicy.KEEP_LAST: "keep_last", HistoryPolicy.KEEP_ALL: "keep_all"}
    return qos_profile_dict(
        reliability="best_effort"
        if qos.reliability == ReliabilityPolicy.BEST_EFFORT
        else "reliable",
        durability=(
            "transient_local" if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL else "volatile"
        ),
        history=history.get(qos.history, "unknown"),
        depth=qos.depth,
        deadline=duration(qos.deadline),
        lifespan=duration(qos.lifespan),
        liveliness_lease_duration=duration(qos.liveliness_lease_duration),
        liveliness="automatic",
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions,
    )


class _TopicSink:
    """The callback of one subscription: write this message, then drain the queue.

    The bag channel is created on the first message, when the publishers' offered QoS can be
    asked for (rosbag2 stores it so that ``ros2 bag play`` offers the same).
    """

    __slots__ = ("recorder", "name", "msgtype", "subscription", "channel", "count", "lost",
                 "last_seq", "several_publishers", "contract_qos", "once_per_stamp",
                 "last_stamp", "repeats", "after_stop")  # fmt: skip

    def __init__(self, recorder: Recorder, name: str, msgtype: str, contract_qos: dict) -> None:
        self.recorder = recorder
        self.name = name
        self.msgtype = msgtype
        self.subscription: Any = None
        self.channel: int | None = None
        self.count = 0
        self.lost = 0
        self.last_seq = 0
        self.several_publishers = False
        self.contract_qos = contract_qos
        self.once_per_stamp = name in ONCE_PER_STAMP
        self.last_stamp = b""  # CDR bytes of the stamp last written (ONCE_PER_STAMP topics)
        self.repeats = 0  # messages not written: the stamp of the one before
        self.after_stop = 0  # messages not written: published after the stop (`Recorder.drain`)

    def __call__(self, data: bytes, info: dict[str, Any]) -> None:
        self._write(data, info)
        sub = self.subscription
        with sub.handle:
            while True:
                taken = sub.handle.take_message(sub.msg_type, True)
                if taken is None:
                    return
                self._write(taken[0], taken[1])

    def _write(self, data: bytes, info: dict[str, Any]) -> None:
        cut = self.recorder.cut_ns
        if cut is not None and (info.get("source_timestamp") or 0) > cut:
            self.after_stop += 1
            return
        seq = info.get("publication_sequence_number") or 0
        if seq <= self.last_seq:
            # several publishers interleave (or one restarted): gaps say nothing any more
            self.several_publishers = True
        elif self.last_seq and seq > self.last_seq + 1:
            self.lost += seq - self.last_seq - 1
        self.last_seq = seq
        if self.once_per_stamp:
            stamp = data[4:12]  # after the 4-byte encapsulation: sec, nanosec of the stamp
            if stamp == self.last_stamp:
                self.repeats += 1
                return
            self.last_stamp = stamp
        if self.channel is None:
            self.channel = self.recorder._open_channel(self)
        received = info.get("received_timestamp") or time.time_ns()
        self.recorder.write(self.channel, received, data, info.get("source_timestamp") or None)
        self.count += 1

    def drain(self) -> int:
        """Take and write everything still queued (used at shutdown); how many were taken."""
        sub = self.subscription
        if sub is None:
            return 0
        taken_count = 0
        with sub.handle:
            while True:
                taken = sub.handle.take_message(sub.msg_type, True)
                if taken is None:
                    return taken_count
                self._write(taken[0], taken[1])
                taken_count += 1


class Recorder(Node):
    """Records topics into a `BagWriter`; publishes its counters on /diagnostics, and its
    per-topic counts on `/recorder/counts` (`msg_tools.recorder_counts`) with the same period.

    Args:
        writer: the open bag (closed by `close`).
        topics: what to record; ``record_all`` adds every topic discovery finds.
        queue_depth: depth of each reliable subscription queue [messages].
        diagnostics_period: /diagnostics and /recorder/counts period [s] (0: none).
        take_period: the loop takes what arrived once per this period [s]; the middleware
            holds up to ``queue_depth`` per topic meanwhile, and each message keeps its
            reception time.
        context: rclpy context (tests use a private one).
    """

    def __init__(
        self,
        writer: BagWriter,
        topics: Sequence[TopicSpec],
        *,
        record_all: bool = False,
        queue_depth: int = 10000,
        diagnostics_period: float = 1.0,
        take_period: float = TAKE_PERIOD_S,
        context: Any = None,
    ) -> None:
        super().__init__(NODE_NAME, context=context)
        self._writer = writer
        self._queue_depth = queue_depth
        self._take_period_ns = round(take_period * 1e9)
        self._record_all = record_all
        self._sinks: dict[str, _TopicSink] = {}
        self._waiting: dict[str, TopicSpec] = {}
        self._incompatible: dict[str, int] = {}
        self._downgrade: set[str] = set()  # durable topics to read volatile (a publisher is)
        self.write_errors = 0
        self._last_error = ""
        self._started = time.monotonic()
        #: Wall-clock time [ns] of the stop once `drain` runs: later messages are not written.
        self.cut_ns: int | None = None
        for spec in topics:
            if spec.msgtype is None:
                self._waiting[spec.name] = spec
            else:
                self._subscribe(spec.name, spec.msgtype, self._contract_qos(spec))
        self._flush_timer = self.create_timer(0.1, self._maybe_flush)
        self._discovery_timer = None
        if self._waiting or record_all:
            self._discovery_timer = self.create_timer(0.2, self._discover)
        self._diag_pub = None
        if diagnostics_period > 0:
            self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
            self._counts_pub = self.create_publisher(String, COUNTS_TOPIC, 10)
            self._diag_timer = self.create_timer(diagnostics_period, self._publish_diagnostics)

    # subscriptions ---------------------------------------------------------------------------

    def _contract_qos(self, spec: TopicSpec) -> QoSProfile:
        if spec.durability in (LATCHED, STREAM):
            return QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=10 if spec.durability == LATCHED else self._queue_depth,
                reliability=ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.TRANSIENT_LOCAL,
            )
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self._queue_depth,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )

    def _adapted_qos(self, topic: str) -> QoSProfile:
        """rosbag2's rule: reliable / transient local only if every publisher offers it."""
        offers = [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]
        reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offers)
        latched = bool(offers) and all(
            q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offers
        )
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self._queue_depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )

    def _subscribe(self, topic: str, msgtype: str, qos: QoSProfile) -> None:
        try:
            cls = message_class(msgtype)
        except ValueError as exc:
            self.get_logger().error(f"not recording {topic}: {exc}")
            return
        contract = _qos_dict(qos)
        contract.update(history="unknown", depth=0)  # what endpoint info reports for publishers
        sink = _TopicSink(self, topic, msgtype, contract)

        self._sinks[topic] = sink
        self._create_subscription(sink, cls, qos)

    def _create_subscription(self, sink: _TopicSink, cls: type, qos: QoSProfile) -> None:
        topic = sink.name
        durable = qos.durability == DurabilityPolicy.TRANSIENT_LOCAL

        def on_incompatible(event: Any) -> None:
            if durable:
                # A publisher that offers less than the contract (a volatile one of the
                # user's): read the topic as its publishers offer it, as rosbag2 does.
                self._downgrade.add(topic)
                return
            self._incompatible[topic] = self._incompatible.get(topic, 0) + 1
            self.get_logger().warning(
                f"{topic}: a publisher's QoS is incompatible with the recorder's "
                f"({event.last_policy_kind}); its messages are not recorded"
            )

        events = SubscriptionEventCallbacks(incompatible_qos=on_incompatible)
        sink.subscription = self.create_subscription(
            cls, topic, sink, qos, raw=True, event_callbacks=events
        )

    def _apply_downgrades(self) -> None:
        """Re-subscribe the durable topics that a publisher offered volatile (see above)."""
        while self._downgrade:
            topic = self._downgrade.pop()
            sink = self._sinks[topic]
            old = sink.subscription
            sink.drain()
            self.destroy_subscription(old)
            qos = self._adapted_qos(topic)
            qos.durability = DurabilityPolicy.VOLATILE
            self.get_logger().info(f"{topic}: a publisher offers volatile; reading it volatile")
            self._create_subscription(sink, old.msg_type, qos)

    def _discover(self) -> None:
        found = dict(self.get_topic_names_and_types())
        for name in list(self._waiting):
            types = found.get(name)
            if types:
                if len(types) > 1:
                    self.get_logger().warning(f"{name} has several types {types}; using {types[0]}")
                del self._waiting[name]
                self._subscribe(name, types[0], self._adapted_qos(name))
        if self._record_all:
            for name, types in found.items():
                if name in self._sinks or name in _SKIPPED_WITH_ALL or not types:
                    continue
                known = PACKAGE_TOPICS.get(name)
                if known and known[0] == types[0]:
                    self._subscribe(name, types[0], self._contract_qos(TopicSpec(name, *known)))
                else:
                    self._subscribe(name, types[0], self._adapted_qos(name))
        if not self._waiting and not self._record_all and self._discovery_timer is not None:
            self._discovery_timer.cancel()

    def _open_channel(self, sink: _TopicSink) -> int:
        offered = [_qos_dict(i.qos_profile) for i in self.get_publishers_info_by_topic(sink.name)]
        for q in offered:
            q.update(history="unknown", depth=0)
        return self._writer.add_topic(
            sink.name, sink.msgtype, offered_qos_profiles=offered or [sink.contract_qos]
        )

    # writing ---------------------------------------------------------------------------------

    def write(self, channel: int, log_time_ns: int, data: bytes, publish_ns: int | None) -> None:
        """Write one message; a failing disk is counted and reported, never raised."""
        try:
            self._writer.write(channel, log_time_ns, data, publish_ns)
        except (OSError, ValueError) as exc:
            self.write_errors += 1
            if self.write_errors == 1:
                self.get_logger().error(f"cannot write to {self._writer.path}: {exc}")
            self._last_error = str(exc)

    def _maybe_flush(self) -> None:
        self._apply_downgrades()
        try:
            self._writer.maybe_flush()
        except (OSError, ValueError) as exc:
            self.write_errors += 1
            self._last_error = str(exc)

    def counts(self) -> dict[str, int]:
        """Messages written per subscribed topic (0 for topics that got none)."""
        return {name: sink.count for name, sink in self._sinks.items()}

    def after_stop(self) -> dict[str, int]:
        """Messages taken after the stop and left out, per topic (those that had any)."""
        return {name: sink.after_stop for name, sink in self._sinks.items() if sink.after_stop}

    def lost(self) -> dict[str, int]:
        """Messages missing upstream per topic, from gaps in the publisher's sequence numbers;
        only for topics whose sequence never went back (one publisher, not restarted)."""
        return {
            name: sink.lost for name, sink in self._sinks.items() if not sink.several_publishers
        }

    def _publish_diagnostics(self) -> None:
        if self._diag_pub is None:
            return
        counts = self.counts()
        self._counts_pub.publish(String(data=counts_to_json(counts)))
        lost = sum(self.lost().values())
        status = DiagnosticStatus(name=RECORDER_STATUS, hardware_id=str(self._writer.path))
        if self.write_errors:
            status.level, status.message = (
                DiagnosticStatus.ERROR,
                f"write errors: {self._last_error}",
            )
        elif self._incompatible:
            status.level = DiagnosticStatus.WARN
            status.message = f"incompatible QoS on {sorted(self._incompatible)}"
        elif lost:
            status.level, status.message = DiagnosticStatus.WARN, f"{lost} messages lost upstream"
        else:
            status.level, status.message = DiagnosticStatus.OK, "recording"
        values = [
            ("path", str(self._writer.path)),
            ("messages", str(sum(counts.values()))),
            ("bytes", str(self._writer.bytes_written)),
            ("flushes", str(self._writer.flushes)),
            ("lost_estimate", str(lost)),
            ("repeats_skipped", str(sum(k.repeats for k in self._sinks.values()))),
            ("write_errors", str(self.write_errors)),
            ("waiting_for_type", ",".join(sorted(self._waiting))),
            ("uptime_s", f"{time.monotonic() - self._started:.1f}"),
        ]
        values += [(count_key(name), str(n)) for name, n in sorted(counts.items())]
        status.values = [KeyValue(key=k, value=v) for k, v in values]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)

    # the loop ----------------------------------------------------------------------------------

    def run(self, executor: SingleThreadedExecutor, stop: Callable[[], bool]) -> None:
        """Record until ``stop()`` (the node's loop).

        Messages are taken by a loop of our own, not by the executor, whose every turn rebuilds
        a wait set over every entity (16 subscriptions, their QoS event handlers, timers,
        services) to dispatch one callback: the loop sleeps ``take_period``, then drains every
        topic, one wake-up per period instead of several per 1 kHz step (the middleware queues
        meanwhile, ``queue_depth`` per topic, and stamps each message's reception). Every
        `SERVICE_NS` the executor serves the timers (flush, discovery, diagnostics), the QoS
        events and the parameter services.
        """
        next_service = next_take = 0
        period = self._take_period_ns
        while not stop():
            now = time.monotonic_ns()
            if now >= next_service:
                next_service = now + SERVICE_NS
                executor.spin_once(timeout_sec=0.0)
            elif now >= next_take:
                next_take = now + period
                for sink in self._sinks.values():
                    sink.drain()
            else:
                time.sleep((min(next_take, next_service) - now) * 1e-9)

    # closing ---------------------------------------------------------------------------------

    def drain(self, cut_ns: int | None = None, quiet: float = DRAIN_QUIET_S,
              limit: float = DRAIN_LIMIT_S) -> None:
        """Write what the middleware still holds for us (called once the loop has stopped).

        Passes over every topic until none has taken anything for ``quiet`` [s] (messages
        still in flight when the signal came arrive during the drain), at most ``limit`` [s].
        The stop is a cut in time: a message published after ``cut_ns`` (wall clock [ns], the
        clock of the middleware's source timestamps; None: now) is taken but not written, so
        that a recording stopped while its publishers run ends at one moment on every topic
        (at most inside one step of a sim that publishes a step's topics one after the other)
        instead of where each topic's last pass happened to end. Counted: `after_stop`.
        """
        self.cut_ns = time.time_ns() if cut_ns is None else cut_ns
        start = last_taken = time.monotonic()
        while True:
            taken = 0
            for sink in self._sinks.values():
                try:
                    taken += sink.drain()
                except Exception as exc:  # context already shut down: nothing left to take
                    self.get_logger().debug(f"drain of {sink.name} stopped: {exc}")
                    return
            now = time.monotonic()
            if taken:
                last_taken = now
            if now - last_taken >= quiet or now - start >= limit:
                return
            time.sleep(0.01)

    def close(self) -> dict[str, int]:
        """Close the bag, adding the subscribed topics that got no message; returns the counts."""
        for sink in self._sinks.values():
            if sink.channel is None:
                try:
                    sink.channel = self._writer.add_topic(
                        sink.name, sink.msgtype, offered_qos_profiles=[sink.contract_qos]
                    )
                except BagError as exc:
                    self.get_logger().warning(f"{sink.name} left out of the bag: {exc}")
        self._writer.close()
        return self.counts()


def format_summary(
    path: Path,
    counts: dict[str, int],
    types: dict[str, str],
    lost: int,
    never_seen: Sequence[str] = (),
    after_stop: int = 0,
) -> str:
    """The text printed at exit: one line per topic with its message count."""
    width = max([len(t) for t in counts] + [5])
    lines = [f"apc_record: wrote {sum(counts.values())} messages to {path}"]
    for topic in sorted(counts):
        lines.append(f"  {topic:<{width}}  {counts[topic]:>9}  {types.get(topic, '')}")
    if lost:
        lines.append(f"  ({lost} messages missing upstream, from publisher sequence gaps)")
    if never_seen:
        lines.append(f"  not recorded (no publisher seen, type unknown): {', '.join(never_seen)}")
    if after_stop:
        lines.append(f"  ({after_stop} messages published after the stop left out: the bag ends "
                     "at the stop on every topic)")
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="apc_record",
        description="Record topics into a rosbag2 bag (metadata.yaml + MCAP, ros2msg schemas). "
                    "SIGINT, SIGTERM or the end of --duration stop it at that moment: what "
                    "was published after it is left out (counted in the summary), so every "
                    "topic ends together.",
    )
    parser.add_argument("-o", "--output", type=Path, help="bag directory (default: timestamped)")
    parser.add_argument(
        "--topics",
        nargs="+",
        metavar="TOPIC",
        help="topics (name or name:pkg/msg/Type); default: the package's interface",
    )
    parser.add_argument("--all", action="store_true", help="also every topic discovery finds")
    parser.add_argument("--duration", type=float, help="stop after this many seconds")
    parser.add_argument("--flush-interval", type=float, default=0.5, help="[s], default 0.5")
    parser.add_argument("--queue-depth", type=int, default=10000, help="per topic, default 10000")
    parser.add_argument("--take-period", type=float, default=TAKE_PERIOD_S,
                        help=f"take what arrived once per this period [s], default "
                             f"{TAKE_PERIOD_S}")
    parser.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    parser.add_argument("--diagnostics-period", type=float, default=1.0,
                        help="of /diagnostics and /recorder/counts [s], 0: off")
    parser.add_argument(
        "--reindex", type=Path, metavar="DIR", help="repair a bag left by a killed recorder"
    )
    return parser


def _reindex_main(path: Path) -> int:
    try:
        result = reindex(path)
    except BagError as exc:
        print(f"apc_record: {exc}", file=sys.stderr)
        return 2
    state = "rewritten" if result.rewritten else "left as it was"
    print(f"apc_record: {path} {state}; {sum(result.counts.values())} messages")
    for topic, n in sorted(result.counts.items()):
        print(f"  {topic}  {n}")
    for note in result.notes:
        print(f"  note: {note}")
    if result.dropped_bytes:
        print(f"  {result.dropped_bytes} bytes after the last complete chunk could not be kept")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``apc_record``; returns the exit code."""
    argv = list(sys.argv if argv is None else ["apc_record", *argv])
    if help_requested(argv[1:]):  # also after --ros-args, which rclpy would refuse
        _parser().print_help()
        return 0
    args = _parser().parse_args(remove_ros_args(argv)[1:])
    if args.reindex is not None:
        return _reindex_main(args.reindex)
    try:
        specs = parse_topics(args.topics) if args.topics else parse_topics(list(PACKAGE_TOPICS))
        if args.queue_depth < 1:
            raise ValueError(f"--queue-depth={args.queue_depth} must be >= 1")
        if not 0.0 < args.take_period <= 0.1:
            raise ValueError(f"--take-period={args.take_period} must be in (0, 0.1] s (the "
                             "publishers keep 1 s of a stream for a reader that lags)")
        output = args.output or Path(datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S"))
        writer = BagWriter(
            output, flush_interval_s=args.flush_interval, compression=args.compression
        )
    except (ValueError, BagError) as exc:
        print(f"apc_record: {exc}", file=sys.stderr)
        return 2

    # Our own handlers: stop the loop, then drain and close with the context still alive. The
    # first signal's time is the cut: what was published after it is left out (Recorder.drain).
    stop: dict[str, Any] = {"requested": False, "at_ns": None}

    def request_stop(signum: int, frame: Any) -> None:
        if not stop["requested"]:
            stop["at_ns"] = time.time_ns()
        stop["requested"] = True

    use_package_profile()
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    try:
        node = Recorder(
            writer,
            specs,
            record_all=args.all,
            queue_depth=args.queue_depth,
            diagnostics_period=args.diagnostics_period,
            take_period=args.take_period,
        )
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        node.run(executor, lambda: stop["requested"]
                 or (deadline is not None and time.monotonic() >= deadline))
        node.drain(stop["at_ns"])  # the signal's time, or now (the duration is over)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # Our handlers stay until the bag is closed: a second signal (a launcher's SIGINT to
        # the group, a second Ctrl-C) only sets the flag again instead of interrupting the
        # writing of the summary and metadata.yaml.
        if node is not None:
            counts = node.close()
            types = {name: sink.msgtype for name, sink in node._sinks.items()}
            lost = sum(node.lost().values())
            print(format_summary(writer.path, counts, types, lost, sorted(node._waiting),
                                 sum(node.after_stop().values())))
            node.destroy_node()
        else:
            writer.close()
        rclpy.try_shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 1 if node is not None and node.write_errors else 0


if __name__ == "__main__":
    sys.exit(main())
