"""What defines a sweep: the scenario, the controllers, the phases, the directions, the force grid
and the survival thresholds (:class:`SweepSettings`, written with every result)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from apc_controller.capture_point import DEFAULT_PUSH_DURATION
from apc_controller.controller_config import ControllerConfig
from apc_controller.scenario import Scenario
from apc_controller.survival import SurvivalConfig
from msg_tools.errors import ConfigError
from sim_bridge.simulator import SimConfig

__all__ = [
    "DEFAULT_PHASES",
    "QUICK_CONTROLLERS",
    "QUICK_DIRECTIONS",
    "SweepSettings",
    "default_phases",
    "direction_angles",
    "direction_key",
    "load_base",
    "sweep_sim_config",
]

DEFAULT_PHASES = ("start", "mid_descent", "bottom")
QUICK_DIRECTIONS = (0.0, 90.0)
QUICK_CONTROLLERS = ("id", "orthogonal")


def default_phases(config: ControllerConfig, dt: float = 0.001) -> dict[str, float]:
    """Push times [s] of the three phases, from the configuration's squat (on the step grid).

    ``start`` 1.0 s; ``mid_descent`` when θ(t) = θ0 + depth / 2 on the way down (the squat
    profile ``s = (1 - cos u)² / 4`` is 1/2 at ``cos u = 1 - √2``); ``bottom`` at half the
    period. For a ``hold`` trajectory the pose does not change and the times only differ.
    """
    period = config.squat_period
    u = math.acos(1.0 - math.sqrt(2.0))
    raw = {"start": 1.0, "mid_descent": u / (2.0 * math.pi) * period, "bottom": 0.5 * period}
    return {name: round(t / dt) * dt for name, t in raw.items()}


def direction_angles(count: int) -> tuple[float, ...]:
    """``count`` directions [deg] evenly spaced from 0 (+x, forward) towards +y (left)."""
    if count < 1:
        raise ConfigError(f"directions={count} must be >= 1")
    return tuple(round(360.0 * i / count, 6) for i in range(count))


def direction_key(angle: float) -> str:
    """The key of a direction [deg] in the results (``"0"``, ``"22.5"``)."""
    return f"{angle:g}"


@dataclass(frozen=True)
class SweepSettings:
    """Everything that defines a sweep (written into sweep.json and the trial file's header).

    Attributes:
        scenario: the base scenario (sim and controller settings; its pushes are ignored).
        controllers: variant names to sweep (``available_variants`` names).
        phases: phase name -> push start time [s].
        directions: push directions [deg] from +x towards +y.
        push_link: the pushed link.
        push_offset: application point in the link frame [m].
        push_duration: [s].
        resolution: force grid step of the bisection [N] (> 0).
        bracket_factor: first upper bracket = this × the capture-point bound (> 0).
        max_force: largest force tried [N] (also the simulator's ``max_push_force`` here).
        survival: the survival thresholds.
    """

    scenario: str
    controllers: tuple[str, ...]
    phases: Mapping[str, float]
    directions: tuple[float, ...]
    push_link: str = "trunk"
    push_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    push_duration: float = DEFAULT_PUSH_DURATION
    resolution: float = 0.25
    bracket_factor: float = 3.0
    max_force: float = 200.0
    survival: SurvivalConfig = field(default_factory=SurvivalConfig)

    def __post_init__(self) -> None:
        for name in ("resolution", "bracket_factor", "max_force", "push_duration"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"{name}={value} must be > 0")
        if not self.controllers:
            raise ConfigError("controllers=() must name at least one controller")
        if not self.phases or not self.directions:
            raise ConfigError("a sweep needs at least one phase and one direction")

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["phases"] = dict(self.phases)
        out["survival"] = self.survival.to_dict()
        return out

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> SweepSettings:
        """The settings :meth:`to_dict` wrote (JSON lists back to tuples).

        Raises:
            ConfigError: a missing or bad field (named in the message).
        """
        try:
            return cls(
                scenario=str(doc["scenario"]),
                controllers=tuple(doc["controllers"]),
                phases={str(k): float(v) for k, v in doc["phases"].items()},
                directions=tuple(float(a) for a in doc["directions"]),
                push_link=str(doc["push_link"]),
                push_offset=tuple(float(x) for x in doc["push_offset"]),  # type: ignore[arg-type]
                push_duration=float(doc["push_duration"]),
                resolution=float(doc["resolution"]),
                bracket_factor=float(doc["bracket_factor"]),
                max_force=float(doc["max_force"]),
                survival=SurvivalConfig(**doc["survival"]),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ConfigError(f"not a sweep's settings: {type(exc).__name__}: {exc}") from exc


def load_base(scenario: str | Path) -> Scenario:
    """The scenario the sweep varies (its pushes are dropped)."""
    return Scenario.from_file(scenario)


def sweep_sim_config(sim: SimConfig, settings: SweepSettings) -> SimConfig:
    """The scenario's simulator settings, with a push limit that admits every tried force."""
    return replace(sim, max_push_force=max(sim.max_push_force, settings.max_force), gui=False)
