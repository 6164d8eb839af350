"""Timed external pushes on links: one `Push`, a `PushSchedule` of them, exact step windows.

Step convention (docs/DESIGN.md): a push is active on step k iff
``start_step <= k < end_step``, with ``start_step = round(start / dt)`` and
``end_step = start_step + max(1, round(duration / dt))``.
A push active on step k acts from ``t_k`` to ``t_{k+1}``, so it delivers the impulse
``force * (end_step - start_step) * dt`` [N·s].

Overlap policy: two pushes on the *same* link may not have intersecting step windows (the second
one is refused with the reason); pushes on *different* links superpose.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from msg_tools.errors import ApcError, ConfigError
from msg_tools.params import flatten_params

Vector3 = tuple[float, float, float]
#: One applied force: (link name, force in world axes [N], offset in the link frame [m]).
AppliedForce = tuple[str, Vector3, Vector3]


class PushRejectedError(ApcError, ValueError):
    """A push cannot be applied; ``reason`` says why in a sentence a user can act on."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


def _vector3(name: str, value: Iterable[float]) -> Vector3:
    """``value`` as a tuple of three finite floats, or PushRejectedError naming ``name``."""
    try:
        items = tuple(float(x) for x in value)
    except (TypeError, ValueError) as exc:
        raise PushRejectedError(f"{name}={value!r} must be 3 numbers") from exc
    if len(items) != 3:
        raise PushRejectedError(f"{name}={value!r} must have 3 components, got {len(items)}")
    for i, x in enumerate(items):
        if not math.isfinite(x):
            raise PushRejectedError(f"{name}[{i}]={x} must be finite")
    return items  # type: ignore[return-value]


@dataclass(frozen=True)
class Push:
    """A constant force on a link over a time window.

    Attributes:
        link: name of the pushed link (any link of the URDF, e.g. ``trunk`` = point A,
            ``waist`` = point B of the paper).
        force: force in world axes [N].
        offset: application point relative to the link's URDF frame origin, in link axes [m].
        start: sim time of the first step the force acts on [s], >= 0.
        duration: how long it acts [s], > 0 (at least one step).

    Raises:
        PushRejectedError: a non-finite or malformed vector, ``start < 0``, ``duration <= 0``,
            an empty link name.
    """

    link: str
    force: Vector3
    offset: Vector3 = (0.0, 0.0, 0.0)
    start: float = 0.0
    duration: float = 0.125

    def __post_init__(self) -> None:
        if not isinstance(self.link, str) or not self.link:
            raise PushRejectedError(f"link={self.link!r} must be a non-empty link name")
        object.__setattr__(self, "force", _vector3("force", self.force))
        object.__setattr__(self, "offset", _vector3("offset", self.offset))
        for name in ("start", "duration"):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError) as exc:
                raise PushRejectedError(f"{name}={value!r} must be a number") from exc
            if not math.isfinite(value):
                raise PushRejectedError(f"{name}={value} must be finite")
            object.__setattr__(self, name, value)
        if self.start < 0.0:
            raise PushRejectedError(f"start={self.start} s must be >= 0")
        if self.duration <= 0.0:
            raise PushRejectedError(f"duration={self.duration} s must be > 0")

    @property
    def magnitude(self) -> float:
        """Norm of the force [N]."""
        return math.sqrt(sum(x * x for x in self.force))

    def start_step(self, dt: float) -> int:
        """First step the push acts on: ``round(start / dt)``."""
        return int(round(self.start / dt))

    def end_step(self, dt: float) -> int:
        """First step after the push: ``start_step + max(1, round(duration / dt))``."""
        return self.start_step(dt) + max(1, int(round(self.duration / dt)))

    def active(self, step: int, dt: float) -> bool:
        """Whether the push acts on step ``step`` (from ``t_step`` to ``t_step + dt``)."""
        return self.start_step(dt) <= step < self.end_step(dt)

    def impulse(self, dt: float) -> Vector3:
        """Impulse delivered over the whole step window [N·s], world axes."""
        span = (self.end_step(dt) - self.start_step(dt)) * dt
        return (self.force[0] * span, self.force[1] * span, self.force[2] * span)


@dataclass
class _Entry:
    push: Push
    start_step: int
    end_step: int


@dataclass
class PushSchedule:
    """The pushes of one simulation, queried every step.

    Args:
        dt: step length [s].
        links: valid link names; None accepts any name.
        max_force: largest accepted force norm [N]; None for no limit.
    """

    dt: float = 0.001
    links: Sequence[str] | None = None
    max_force: float | None = None
    _entries: list[_Entry] = field(default_factory=list, init=False, repr=False)
    # Cache of forces_at: the applied forces are constant on [_lo, _hi).
    _lo: int = field(default=0, init=False, repr=False)
    _hi: int = field(default=-1, init=False, repr=False)
    _cached: tuple[AppliedForce, ...] = field(default=(), init=False, repr=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt) and self.dt > 0.0):
            raise ValueError(f"dt={self.dt} s must be > 0")
        if self.max_force is not None and not self.max_force > 0.0:
            raise ValueError(f"max_force={self.max_force} N must be > 0")
        if self.links is not None:
            self.links = tuple(self.links)

    @property
    def pushes(self) -> tuple[Push, ...]:
        """Every push accepted so far (past, running, pending), running ones cut at cancel."""
        return tuple(e.push for e in self._entries)

    def window(self, push: Push) -> tuple[int, int]:
        """``(start_step, end_step)`` of ``push`` at this schedule's ``dt``."""
        return push.start_step(self.dt), push.end_step(self.dt)

    def check(self, push: Push, now_step: int | None = None) -> None:
        """Raise PushRejectedError if ``add(push, now_step)`` would refuse it; change nothing."""
        if self.links is not None and push.link not in self.links:
            raise PushRejectedError(
                f"unknown link '{push.link}'; valid links: {', '.join(self.links)}"
            )
        if self.max_force is not None and push.magnitude > self.max_force:
            raise PushRejectedError(
                f"force norm {push.magnitude:.6g} N exceeds max_force={self.max_force:.6g} N"
            )
        start, end = self.window(push)
        if now_step is not None and start < now_step:
            raise PushRejectedError(
                f"start={push.start:.6g} s (step {start}) is in the past: now is step {now_step}"
                f" ({now_step * self.dt:.6g} s)"
            )
        for e in self._entries:
            if e.push.link == push.link and start < e.end_step and e.start_step < end:
                raise PushRejectedError(
                    f"overlaps the push on '{push.link}' over steps [{e.start_step}, {e.end_step})"
                    f" (t = {e.start_step * self.dt:.6g}..{e.end_step * self.dt:.6g} s); pushes on"
                    " the same link may not overlap"
                )

    def add(self, push: Push, now_step: int | None = None) -> None:
        """Schedule ``push``.

        Args:
            push: the push.
            now_step: the next step to be simulated; a push starting before it is refused.

        Raises:
            PushRejectedError: unknown link, force above ``max_force``, start in the past,
                overlap with a push on the same link.
        """
        self.check(push, now_step)
        start, end = self.window(push)
        self._entries.append(_Entry(push, start, end))
        self._invalidate()

    def cancel(self, now_step: int) -> int:
        """Remove pushes that have not started and end running ones at ``now_step``.

        Returns:
            how many pushes were removed or cut short.
        """
        kept: list[_Entry] = []
        changed = 0
        for e in self._entries:
            if e.start_step >= now_step:
                changed += 1
                continue
            if e.end_step > now_step:
                changed += 1
                e.end_step = now_step
                e.push = replace(e.push, duration=(now_step - e.start_step) * self.dt)
            kept.append(e)
        self._entries = kept
        self._invalidate()
        return changed

    def clear(self) -> None:
        """Forget every push."""
        self._entries = []
        self._invalidate()

    def active_pushes(self, step: int) -> tuple[Push, ...]:
        """The pushes acting on ``step``."""
        return tuple(e.push for e in self._entries if e.start_step <= step < e.end_step)

    def forces_at(self, step: int) -> tuple[AppliedForce, ...]:
        """``(link, force [N] world, offset [m] link frame)`` of every push acting on ``step``.

        Constant time between window boundaries (the result is cached and shared: do not mutate).
        """
        if self._lo <= step < self._hi:
            return self._cached
        lo, hi = -(2**62), 2**62
        active: list[AppliedForce] = []
        for e in self._entries:
            if e.start_step <= step < e.end_step:
                active.append((e.push.link, e.push.force, e.push.offset))
                lo = max(lo, e.start_step)
                hi = min(hi, e.end_step)
            elif e.end_step <= step:
                lo = max(lo, e.end_step)
            else:
                hi = min(hi, e.start_step)
        self._lo, self._hi, self._cached = lo, hi, tuple(active)
        return self._cached

    def _invalidate(self) -> None:
        self._lo, self._hi, self._cached = 0, -1, ()


# -- the /sim/push request and the /sim/accepted_pushes acknowledgement (docs/DESIGN.md) --------

_REQUEST_KEYS = {"id", "link", "force", "offset", "start", "duration"}


@dataclass(frozen=True)
class PushRequest:
    """One ``/sim/push`` request: a push and the sender's id for it (None: no id given)."""

    push: Push
    id: int | None = None


def push_to_json(push_id: int, push: Push) -> str:
    """The ``/sim/push`` request text of ``push`` with id ``push_id``."""
    return json.dumps(
        {
            "id": push_id,
            "link": push.link,
            "force": list(push.force),
            "offset": list(push.offset),
            "start": push.start,
            "duration": push.duration,
        }
    )


def _is_number(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def push_request_from_json(text: str) -> PushRequest | None:
    """A ``/sim/push`` JSON text -> the request, or None for ``{"cancel": true}``.

    ``start`` may be omitted (= as soon as possible); ``offset`` defaults to zero; ``id`` is an
    optional integer (a request repeated with the same id and push is the same request).

    Raises:
        PushRejectedError: not JSON, not an object, unknown or missing keys, wrong types,
            non-finite values, ``duration <= 0``.
    """
    try:
        request = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise PushRejectedError(f"not JSON: {exc}") from exc
    if not isinstance(request, dict):
        raise PushRejectedError(f"must be a JSON object, got {type(request).__name__}")
    if "cancel" in request:
        if request["cancel"] is not True or set(request) - {"cancel", "id"}:
            raise PushRejectedError('a cancel request is {"cancel": true} (with an optional id)')
        return None
    unknown = sorted(set(request) - _REQUEST_KEYS)
    if unknown:
        raise PushRejectedError(f"unknown keys {unknown}; valid: {sorted(_REQUEST_KEYS)}")
    missing = [k for k in ("link", "force", "duration") if k not in request]
    if missing:
        raise PushRejectedError(f"missing keys {missing}")
    if not isinstance(request["link"], str):
        raise PushRejectedError(f"link={request['link']!r} must be a string")
    for key in ("force", "offset"):
        value = request.get(key, [0.0, 0.0, 0.0])
        if not isinstance(value, list) or not all(_is_number(x) for x in value):
            raise PushRejectedError(f"{key}={value!r} must be a list of 3 numbers")
    for key in ("start", "duration"):
        if key in request and not _is_number(request[key]):
            raise PushRejectedError(f"{key}={request[key]!r} must be a number")
    push_id = request.get("id")
    if push_id is not None and (not isinstance(push_id, int) or isinstance(push_id, bool)):
        raise PushRejectedError(f"id={push_id!r} must be an integer")
    push = Push(
        link=request["link"],
        force=tuple(request["force"]),
        offset=tuple(request.get("offset", (0.0, 0.0, 0.0))),
        start=request.get("start", 0.0),
        duration=request["duration"],
    )
    return PushRequest(push, push_id)


def accepted_to_json(accepted: Sequence[tuple[int, int]]) -> str:
    """The ``/sim/accepted_pushes`` text: the (id, start step) of each request with an id that
    the simulator accepted since its last reset, oldest first."""
    return json.dumps({"accepted": [[i, s] for i, s in accepted]})


def accepted_from_json(text: str) -> list[tuple[int, int]]:
    """Inverse of `accepted_to_json`.

    Raises:
        PushRejectedError: not the format of `accepted_to_json`.
    """
    try:
        entries = json.loads(text)["accepted"]
        return [(int(i), int(s)) for i, s in entries]
    except (ValueError, KeyError, TypeError, RecursionError) as exc:
        raise PushRejectedError(f"not an accepted-pushes message: {exc}") from exc


# -- schedules of timed pushes ------------------------------------------------------------------

#: The fields of one scheduled push (``schedule.<name>.<field>``) and the ones it must have.
SCHEDULE_FIELDS = ("link", "force", "offset", "start", "duration")
SCHEDULE_REQUIRED = ("link", "force", "start")


def pushes_from_schedule(
    params: Mapping[str, Any], check: Callable[[Push], None] | None = None
) -> tuple[Push, ...]:
    """The pushes of a ``schedule`` parameter group (flat ``schedule.*`` names or nested), in
    ``schedule.names`` order: what a scenario file and the disturbance node's parameters hold.

    Args:
        params: ``schedule.names`` and ``schedule.<name>.<field>`` (`SCHEDULE_FIELDS`; a field
            that is None counts as absent).
        check: more checks of each push (the node's links and force limit), raising
            `PushRejectedError` with the reason.

    Raises:
        ConfigError: a missing entry or field, or a push refused (says which and why).
    """
    flat = flatten_params(params)
    names = flat.get("schedule.names", [])
    if isinstance(names, str) or not all(isinstance(n, str) for n in names):
        raise ConfigError(f"schedule.names={names!r} must be a list of names")
    if len(set(names)) != len(names):
        raise ConfigError(f"schedule.names={list(names)} has duplicates")
    known = {"schedule.names"}
    pushes = []
    for name in names:
        prefix = f"schedule.{name}."
        given = {k[len(prefix) :]: v for k, v in flat.items() if k.startswith(prefix)}
        known.update(prefix + k for k in given)
        fields = {k: v for k, v in given.items() if v is not None}
        missing = [f for f in SCHEDULE_REQUIRED if f not in fields]
        if missing:
            raise ConfigError(f"schedule.{name}: missing {', '.join(missing)}")
        extra = set(fields) - set(SCHEDULE_FIELDS)
        if extra:
            raise ConfigError(
                f"schedule.{name}: unknown field(s) {', '.join(sorted(extra))}; valid: "
                f"{', '.join(SCHEDULE_FIELDS)}"
            )
        try:
            push = Push(**{k: list(v) if isinstance(v, (list, tuple)) else v
                           for k, v in fields.items()})
            if check is not None:
                check(push)
        except (PushRejectedError, TypeError) as exc:
            raise ConfigError(f"schedule.{name}: {exc}") from exc
        pushes.append(push)
    stray = sorted(k for k in flat if k.startswith("schedule.") and k not in known)
    if stray:
        raise ConfigError(f"{', '.join(stray)}: not in schedule.names={list(names)}")
    return tuple(pushes)
