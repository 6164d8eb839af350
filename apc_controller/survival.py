"""What "the robot survives a push" means: the one definition the sweep and its checks use.

A run survives a push when all three hold:

1. **tilt**: the foot tilt (angle between the sole's z axis and world z) is never above
   ``max_tilt_deg`` (default 5°) anywhere in the log;
2. **touch**: no link but the foot touches the ground anywhere in the log;
3. **recovery**: from ``recovery_time`` (default 2 s) after the push ends to the end of the log,
   every joint's tracking error ``|q - q_ref|`` is below ``max_joint_error`` (default
   0.05 rad ≈ 2.9°; the unpushed squat tracks within 1e-3 rad, so the bound only excuses a
   slowly decaying error, not a lost pose). The log must reach that instant.

The push "ends" at ``end_step(dt) * dt``, the first step without its force (docs/DESIGN.md).

Touching is read from the simulator's ``fallen`` flag, which is "a link other than the foot on
the ground *or* foot tilt above the simulator's ``fall_tilt_deg``": a step with ``fallen`` and a
tilt below that threshold is a touch. (A tilt above it fails check 1 anyway, since
``max_tilt_deg`` must not exceed ``sim_fall_tilt_deg``.)

The sweep stops a trial as soon as :meth:`SurvivalConfig.clearly_failed` (checks 1 and 2 fail on
that step); such a truncated log still gets the right verdict.

Besides the verdict, :class:`SurvivalVerdict` reports the numbers: the largest tilt, whether a
link touched, the recovery error, when it first failed. The issue's target (foot tilt < 2° in
every survived push) is :meth:`SurvivalVerdict.within_tilt_target`, reported, not required.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Protocol

import numpy as np

from msg_tools.errors import ConfigError
from sim_bridge.push import Push

__all__ = ["REASONS", "RunLog", "SurvivalConfig", "SurvivalVerdict", "survives"]

#: Verdict reasons, in the order the checks run.
REASONS = ("survived", "tilt", "touched", "incomplete", "not_recovered")


class RunLog(Protocol):
    """What :func:`survives` reads (an :class:`~apc_controller.loop.OfflineLog` has it).

    Attributes: ``dt`` [s]; per step (N rows): ``t`` [s], ``q`` and ``q_ref`` (N, n) [rad],
    ``foot_tilt`` [rad], ``fallen`` (bool).
    """

    dt: float
    t: np.ndarray
    q: np.ndarray
    q_ref: np.ndarray
    foot_tilt: np.ndarray
    fallen: np.ndarray


@dataclass(frozen=True)
class SurvivalConfig:
    """Thresholds of the survival test.

    Attributes:
        max_tilt_deg: largest allowed foot tilt [deg] (> 0).
        recovery_time: time after the push's end when the joint errors must be small [s] (>= 0).
        max_joint_error: bound on every joint's |q - q_ref| from then on [rad] (> 0).
        sim_fall_tilt_deg: the simulator's ``fall_tilt_deg`` [deg], to tell a touch from a
            tilt in its ``fallen`` flag; must be >= ``max_tilt_deg``.
        target_tilt_deg: the issue's tilt target for survived pushes [deg] (reported only).

    Raises:
        ConfigError: a value out of range (field, value and bound in the message).
    """

    max_tilt_deg: float = 5.0
    recovery_time: float = 2.0
    max_joint_error: float = 0.05
    sim_fall_tilt_deg: float = 15.0
    target_tilt_deg: float = 2.0

    def __post_init__(self) -> None:
        for name, strict in (
            ("max_tilt_deg", True),
            ("recovery_time", False),
            ("max_joint_error", True),
            ("sim_fall_tilt_deg", True),
            ("target_tilt_deg", True),
        ):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"{name}={value!r} must be a number") from exc
            if not math.isfinite(value) or (value <= 0.0 if strict else value < 0.0):
                raise ConfigError(f"{name}={value} must be {'>' if strict else '>='} 0")
            object.__setattr__(self, name, value)
        if self.max_tilt_deg > self.sim_fall_tilt_deg:
            raise ConfigError(
                f"max_tilt_deg={self.max_tilt_deg} must be <= sim_fall_tilt_deg="
                f"{self.sim_fall_tilt_deg} (else a tilt could pass as a touch)"
            )

    @property
    def max_tilt(self) -> float:
        """``max_tilt_deg`` in [rad]."""
        return math.radians(self.max_tilt_deg)

    def clearly_failed(self, foot_tilt: float, fallen: bool) -> bool:
        """Whether one step already decides the verdict (tilt above the bound, or a touch).

        Args:
            foot_tilt: the step's foot tilt [rad].
            fallen: the simulator's flag on that step.
        """
        return bool(fallen) or foot_tilt > self.max_tilt

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class SurvivalVerdict:
    """The verdict on one pushed run, with the numbers behind it.

    Attributes:
        survived: every check passed.
        reason: the first failing check (see :data:`REASONS`), ``survived`` otherwise.
        max_tilt: largest foot tilt in the log [rad].
        touched: a link other than the foot touched the ground.
        recovery_error: largest |q - q_ref| over joints and the rows from the check time on
            [rad]; NaN if the log ends before (or the run failed before it).
        check_time: push end + recovery time [s].
        failure_time: first time a tilt or touch failure showed [s]; None if none did.
        steps: rows in the log.
    """

    survived: bool
    reason: str
    max_tilt: float
    touched: bool
    recovery_error: float
    check_time: float
    failure_time: float | None
    steps: int

    @property
    def max_tilt_deg(self) -> float:
        return math.degrees(self.max_tilt)

    def within_tilt_target(self, target_deg: float = 2.0) -> bool:
        """The issue's target: largest foot tilt below ``target_deg`` [deg]."""
        return self.max_tilt_deg < target_deg

    def to_dict(self) -> dict[str, object]:
        out = asdict(self)
        out["max_tilt_deg"] = self.max_tilt_deg
        for key in ("recovery_error",):
            if not math.isfinite(out[key]):
                out[key] = None  # JSON has no NaN
        return out


def survives(log: RunLog, push: Push, config: SurvivalConfig | None = None) -> SurvivalVerdict:
    """Judge one run against the survival definition (module docstring).

    Args:
        log: the run (rows in time order; may stop early after a clear failure).
        push: the push it was given (its window sets the recovery check time).
        config: thresholds (defaults: 5°, 2 s, 0.05 rad).

    Returns:
        The verdict; never raises on a short or non-finite log (those fail).
    """
    config = config if config is not None else SurvivalConfig()
    dt = float(log.dt)
    t = np.asarray(log.t, dtype=float)
    tilt = np.asarray(log.foot_tilt, dtype=float)
    fallen = np.asarray(log.fallen, dtype=bool)
    steps = len(t)
    check_time = push.end_step(dt) * dt + config.recovery_time
    # A NaN tilt counts as over the bound.
    tilt_for_max = np.where(np.isfinite(tilt), tilt, np.inf)
    max_tilt = float(np.max(tilt_for_max)) if steps else 0.0

    over = tilt_for_max > config.max_tilt
    sim_tilt = math.radians(config.sim_fall_tilt_deg)
    touch = fallen & ~(tilt_for_max > sim_tilt)
    touched = bool(np.any(touch))

    def first_time(mask: np.ndarray) -> float:
        return float(t[int(np.argmax(mask))])

    failure = over | touch
    failure_time = first_time(failure) if np.any(failure) else None
    base = dict(
        max_tilt=max_tilt,
        touched=touched,
        check_time=check_time,
        failure_time=failure_time,
        steps=steps,
    )
    if np.any(over) and (not touched or first_time(over) <= first_time(touch)):
        return SurvivalVerdict(False, "tilt", recovery_error=math.nan, **base)
    if touched:
        return SurvivalVerdict(False, "touched", recovery_error=math.nan, **base)

    # Rows at or after the check time (half a step of slack for float times).
    window = t >= check_time - 0.5 * dt
    if not np.any(window):
        return SurvivalVerdict(False, "incomplete", recovery_error=math.nan, **base)
    error = np.abs(np.asarray(log.q, dtype=float)[window] - np.asarray(log.q_ref)[window])
    error = np.where(np.isfinite(error), error, np.inf)
    recovery_error = float(np.max(error))
    if not recovery_error < config.max_joint_error:
        return SurvivalVerdict(False, "not_recovered", recovery_error=recovery_error, **base)
    return SurvivalVerdict(True, "survived", recovery_error=recovery_error, **base)
