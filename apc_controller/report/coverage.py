"""What a recording holds, per topic and step, before anything is computed from it.

A run publishes, for every step ``k`` (stamp ``k * dt``), one message on each of the per-step
(1 kHz) topics: the sim's state topics (`STATE_TOPICS`) and, for each state it receives, the
controller's answer (`ANSWER_TOPICS`; the last state of a run may go unanswered). A topic
*covers* a step when it holds at least one message with that stamp: repeated messages of a step
(the re-sends of state 0) count once.

The controller explains its answers (`EXPLAIN_TOPICS`) for every state, or for the first state
it answers in each ``explain_period`` (its parameter, 0.01 s by default), and the sim publishes
``/sim/foot_pose`` every step or at its ``foot_pose_rate`` (`PERIODIC_TOPICS`): such a topic
holds one message per period of ``every`` steps (its median gap), and covers a period when it
holds a message stamped in it; a period that begins before the span is not expected.

The sim publishes the push it applies (`ON_CHANGE_TOPICS`) on change: with state 0 and on the
first step of each change, the value holding until the next message. Such a topic covers the
steps from its first message on: a recording that lacks the message of the span's first step
(a hole at the ``start``) does not know the push there; it has no other holes.

The run's span is the first to the last step that any per-step topic holds, except that a
recording stopped while the sim runs ends at one moment (``apc_record`` cuts at its stop), which
can fall inside a step: the sim publishes a step's wrench and pose (`BEFORE_STATE_TOPICS`)
before its state, so those two may hold one step more than ``/joint_states``; the span then
ends with the last state (any other topic past it, or a step more, and the state has a hole).
A *hole* is a run of steps of that span that one topic lacks (at the ``start``, ``inside``, at
the ``end``, or ``all`` of it when the bag declares the topic and holds no message of it); the
answer topics are not expected to hold the last step. The bag is complete when no topic has a
hole. Topics that the bag does not declare at all are ``absent`` (a recording of a chosen
subset), not holes, and so is a topic published only on request (`ON_REQUEST_TOPICS`) of which
it holds nothing. The *window* is the steps every present topic covers, first to last: the
metrics are computed on it, so that a recording started in the middle of a run compares like
with like.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: ``/clock`` is not one: the sim publishes it at ``clock_rate`` (100 Hz by default).
STATE_TOPICS = (
    "/joint_states",
    "/foot/wrench",
    "/foot/ankle_wrench",
    "/sim/foot_pose",
)
#: Stamped topics the sim publishes on change, the value holding from a message's stamp on.
ON_CHANGE_TOPICS = ("/sim/applied_wrench",)
ANSWER_TOPICS = ("/joint_commands", "/apc/zmp", "/apc/zmp_model", "/apc/active", "/apc/reference")
#: The sim's topics it publishes before ``/joint_states`` within a step (the controller's inputs
#: first): a recording cut inside its last step may hold them for one state more.
BEFORE_STATE_TOPICS = ("/foot/wrench", "/sim/foot_pose")
#: The stamped topics the coverage judges (per step, on change, or once per period).
STEP_TOPICS = STATE_TOPICS + ON_CHANGE_TOPICS + ANSWER_TOPICS
#: The answer topics that explain the command, published every state or once per
#: ``explain_period`` (apc_controller's parameter).
EXPLAIN_TOPICS = ("/apc/zmp", "/apc/zmp_model", "/apc/active", "/apc/reference")
#: Per-step topics a run publishes only when asked: the ankle F/T sensor, with the sim's
#: ``publish_ankle_wrench`` (what a controller with ``zmp_source: ankle_sensor`` reads). A
#: recording that holds no message of one had it off (absent, not a hole); one that holds some
#: must hold every step, like any per-step topic.
ON_REQUEST_TOPICS = ("/foot/ankle_wrench",)
#: Per-step topics that may come once per period of steps instead (see the module docstring).
PERIODIC_TOPICS = (*EXPLAIN_TOPICS, "/sim/foot_pose")


def run_topics(ankle_wrench: bool) -> tuple[str, ...]:
    """The per-step topics of a run whose sim publishes (or not) ``/foot/ankle_wrench``, in
    `STEP_TOPICS` order."""
    return tuple(t for t in STEP_TOPICS if ankle_wrench or t not in ON_REQUEST_TOPICS)


@dataclass(frozen=True)
class Hole:
    """Steps ``first..last`` (inclusive, step = stamp / dt) that ``topic`` does not hold.

    Attributes:
        where: ``start``, ``inside``, ``end`` (of the run's span) or ``all``.
    """

    topic: str
    first: int
    last: int
    where: str

    @property
    def steps(self) -> int:
        """Number of missing steps."""
        return self.last - self.first + 1

    def describe(self, dt: float) -> str:
        """One line for a person, e.g. "/joint_commands begins 274 steps late (5000..5273)"."""
        if self.first == self.last:
            span = f"step {self.first}, {self.first * dt:.3f} s"
        else:
            span = (f"steps {self.first}..{self.last}, "
                    f"{self.first * dt:.3f}..{self.last * dt:.3f} s")  # fmt: skip
        n = f"{self.steps} step{'s' if self.steps > 1 else ''}"
        lead = {
            "start": f"begins {n} late",
            "end": f"ends {n} early",
            "inside": f"misses {n}",
            "all": "holds no message",
        }[self.where]
        return f"{self.topic} {lead} ({span})"


@dataclass(frozen=True)
class TopicCoverage:
    """One per-step topic: messages, distinct steps, first and last step, holes."""

    topic: str
    messages: int
    steps: int
    first: int | None
    last: int | None
    holes: tuple[Hole, ...] = ()
    every: int = 1  # steps per message (an explanation topic may be published once per period)
    on_change: bool = False  # published on change (`ON_CHANGE_TOPICS`): no steps expected

    @property
    def missing(self) -> int:
        """Steps of the span this topic should hold and does not."""
        return sum(h.steps for h in self.holes)


@dataclass(frozen=True)
class Coverage:
    """The coverage of a recording (see the module docstring).

    Attributes:
        dt: step [s].
        first, last: the run's span [steps], None if no per-step topic holds a message.
        window: (first, last) [steps] every present topic covers, None if they share none.
        topics: per present per-step topic, in `STEP_TOPICS` order.
        absent: per-step topics the recording does not declare.
    """

    dt: float
    first: int | None
    last: int | None
    window: tuple[int, int] | None
    topics: tuple[TopicCoverage, ...] = ()
    absent: tuple[str, ...] = ()
    holes: tuple[Hole, ...] = field(default=())

    @property
    def complete(self) -> bool:
        """No present per-step topic misses a step of the span."""
        return not self.holes

    def window_is_span(self) -> bool:
        """The window is the whole span (nothing to cut before computing)."""
        return self.window is not None and self.window == (self.first, self.last)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form, what metrics.json carries under ``coverage``."""
        return {
            "complete": self.complete,
            "step_s": self.dt,
            "span_steps": None if self.first is None else [self.first, self.last],
            "window_steps": None if self.window is None else list(self.window),
            "topics": {
                c.topic: {
                    "messages": c.messages,
                    "steps": c.steps,
                    "first": c.first,
                    "last": c.last,
                    "every_steps": c.every,
                    "on_change": c.on_change,
                    "repeated": c.messages - c.steps,
                    "missing": c.missing,
                    "holes": [[h.first, h.last] for h in c.holes],
                }
                for c in self.topics
            },
            "absent": list(self.absent),
            "holes": [
                {"topic": h.topic, "first": h.first, "last": h.last, "steps": h.steps,
                 "where": h.where, "text": h.describe(self.dt)}
                for h in self.holes
            ],  # fmt: skip
        }


def _runs(steps: np.ndarray) -> list[tuple[int, int]]:
    """[(first, last)] of the runs of consecutive integers in a sorted array."""
    if not len(steps):
        return []
    breaks = np.flatnonzero(np.diff(steps) != 1)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [len(steps) - 1]])
    return [(int(steps[s]), int(steps[e])) for s, e in zip(starts, ends, strict=True)]


def explained_every(held: np.ndarray) -> int:
    """Steps per message of a periodic topic (`PERIODIC_TOPICS`) holding steps ``held``
    (sorted, distinct): the median gap between them, 1 for a topic published every step or
    holding < 3 steps."""
    if len(held) < 3:
        return 1
    return max(1, int(np.rint(np.median(np.diff(held)))))


def _lacking(held: np.ndarray, first: int, end: int, every: int) -> list[tuple[int, int]]:
    """[(first, last)] of the runs of steps of ``first..end`` that a topic holding ``held``
    lacks: steps for a per-step topic (``every`` 1), else the periods of ``every`` steps
    (``k * every .. k * every + every - 1``) that begin in ``first..end`` and hold none (a
    recording that begins inside a period lacks the message sent before it began; the last
    period may be cut short by the end of the run)."""
    if every == 1:
        expected = np.arange(first, end + 1, dtype=np.int64)
        return _runs(np.setdiff1d(expected, held, assume_unique=True))
    periods = np.arange(-(-first // every), end // every + 1, dtype=np.int64)
    empty = np.setdiff1d(periods, np.unique(held // every), assume_unique=True)
    return [(a * every, min(b * every + every - 1, end)) for a, b in _runs(empty)]


def _where(a: int, b: int, first: int, end: int, every: int) -> str:
    """Where a hole ``a..b`` lies in the span ``first..end`` (its first or last period of
    ``every`` steps: the start or the end)."""
    return "start" if a < first + every else "end" if b > end - every else "inside"


def check_coverage(
    stamps_ns: Mapping[str, np.ndarray],
    messages: Mapping[str, int],
    dt: float,
    declared: Iterable[str] | None = None,
) -> Coverage:
    """Which steps each per-step topic holds, its holes, and the window they all cover.

    Args:
        stamps_ns: per topic, the stamps [ns] of its messages (repeats allowed, any order);
            topics not in `STEP_TOPICS` are ignored.
        messages: per topic, its message count (repeats included).
        dt: step [s], > 0; a stamp ``s`` is step ``round(s / dt)``.
        declared: topics the recording declares (default: the keys of ``stamps_ns``); a
            declared per-step topic without a message is a hole over the whole span, unless
            it is published on request only (`ON_REQUEST_TOPICS`): then it is absent.

    Returns:
        The `Coverage`.
    """
    dt_ns = dt * 1e9
    declared = set(stamps_ns if declared is None else declared)
    steps = {
        topic: np.unique(np.rint(np.asarray(stamps_ns[topic], dtype=np.int64) / dt_ns)).astype(
            np.int64)
        for topic in STEP_TOPICS
        if topic in stamps_ns and len(stamps_ns[topic])
    }  # fmt: skip
    absent = tuple(t for t in STEP_TOPICS
                   if (t not in declared or t in ON_REQUEST_TOPICS) and t not in steps)
    if not steps:
        empty = tuple(TopicCoverage(t, 0, 0, None, None) for t in STEP_TOPICS
                      if t in declared and t not in absent)
        return Coverage(dt, None, None, None, empty, absent)
    per_step = [s for t, s in steps.items() if t not in ON_CHANGE_TOPICS] or list(steps.values())
    first = min(int(s[0]) for s in per_step)
    last = max(int(s[-1]) for s in per_step)
    state = steps.get("/joint_states")
    if state is not None and last == int(state[-1]) + 1 and all(
            int(s[-1]) < last for t, s in steps.items() if t not in BEFORE_STATE_TOPICS):
        last -= 1  # cut inside the last step: its state was not sent yet
    topics, holes = [], []
    w0, w1 = first, last
    for topic in STEP_TOPICS:
        if topic not in steps:
            if topic in declared and topic not in absent:
                hole = Hole(topic, first, last, "all")
                topics.append(TopicCoverage(topic, int(messages.get(topic, 0)), 0, None, None,
                                            (hole,)))  # fmt: skip
                holes.append(hole)
            continue
        held = steps[topic]
        if topic in ON_CHANGE_TOPICS:  # known from its first message on
            own = ([Hole(topic, first, int(held[0]) - 1, "start")]
                   if held[0] > first else [])  # fmt: skip
            topics.append(TopicCoverage(topic, int(messages.get(topic, len(held))), len(held),
                                        int(held[0]), int(held[-1]), tuple(own),
                                        on_change=True))  # fmt: skip
            holes += own
            w0 = max(w0, int(held[0]))
            continue
        answer = topic in ANSWER_TOPICS
        end = last - 1 if answer else last  # the last state needs no answer
        every = explained_every(held) if topic in PERIODIC_TOPICS else 1
        own = [Hole(topic, a, b, _where(a, b, first, end, every))
               for a, b in _lacking(held, first, end, every)]
        topics.append(TopicCoverage(topic, int(messages.get(topic, len(held))), len(held),
                                    int(held[0]), int(held[-1]), tuple(own), every))  # fmt: skip
        holes += own
        # A topic covers from its first message's period to its last one's; its first and
        # last periods (of every steps) reach the span's edges.
        lo, hi = int(held[0]) // every * every, int(held[-1]) // every * every + every - 1
        w0 = max(w0, first if held[0] < first + every else lo)
        w1 = min(w1, last if held[-1] > end - every else min(hi + (1 if answer else 0), last))
    window = (w0, w1) if w0 <= w1 else None
    return Coverage(dt, first, last, window, tuple(topics), absent, tuple(holes))


def summary_lines(coverage: Mapping[str, Any]) -> list[str]:
    """Lines for the printed summary from `Coverage.to_dict` (or the ``coverage`` of
    metrics.json): the verdict, then one line per topic."""
    c = coverage
    topics = c.get("topics") or {}
    if c.get("span_steps") is None:
        return ["  coverage: no per-step topic holds a message"]
    first, last = c["span_steps"]
    if c["complete"]:
        head = f"  coverage: complete, every per-step topic holds steps {first}..{last}"
    else:
        head = (f"  coverage: INCOMPLETE, {len(c['holes'])} hole(s) in steps {first}..{last}; "
                f"{window_text(c)}")  # fmt: skip
    lines = [head]
    width = max((len(t) for t in topics), default=0)
    for topic, t in topics.items():
        span = "none" if t["first"] is None else f"{t['first']}..{t['last']}"
        extra = f", {t['repeated']} repeated" if t["repeated"] else ""
        gaps = f", MISSING {t['missing']} steps" if t["missing"] else ""
        every = t.get("every_steps", 1)
        rate = (" (on change)" if t.get("on_change") else
                f" (one per {every} steps)" if every > 1 else "")  # fmt: skip
        lines.append(
            f"    {topic:<{width}}  {span:>13}  {t['steps']} steps{rate}{extra}{gaps}")
    for hole in c.get("holes") or ():
        lines.append(f"    hole: {hole['text']}")
    if c.get("absent"):
        lines.append(f"    not recorded: {', '.join(c['absent'])}")
    return lines


def window_text(coverage: Mapping[str, Any]) -> str:
    """What the metrics of an incomplete recording are computed on, in words."""
    window, span = coverage.get("window_steps"), coverage.get("span_steps")
    if window is None:
        return "no step is covered by every topic: metrics from what each topic holds"
    if window == span:
        return "metrics on every step, the holes left out of the series that have them"
    return (f"metrics on steps {window[0]}..{window[1]} of {span[0]}..{span[1]}, the window "
            "every topic covers")
