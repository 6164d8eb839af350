"""Reference trajectories: ``sample(t) -> (q_r, v_r, a_r)`` with analytic derivatives."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Protocol

import numpy as np

from msg_tools.errors import ConfigError, FrameNotFoundError
from msg_tools.paths import ROBOT_JOINTS

__all__ = [
    "DEFAULT_SQUAT_RATIOS",
    "HoldPose",
    "SquatTrajectory",
    "Trajectory",
    "squat_profile",
]

#: Squat pattern: joint -> multiple of θ(t). Knee bends by 2θ, ankle and hip pitch by θ each,
#: so the shank leans forward, the thigh back and the trunk stays upright.
DEFAULT_SQUAT_RATIOS: Mapping[str, float] = {"ankle_pitch": 1.0, "knee": -2.0, "hip_pitch": 1.0}


class Trajectory(Protocol):
    """A joint reference: positions [rad], velocities [rad/s], accelerations [rad/s²]."""

    joint_names: tuple[str, ...]

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_r (n,), v_r (n,), a_r (n,)) at time ``t`` [s]."""
        ...


def squat_profile(t: float, period: float) -> tuple[float, float, float]:
    """The normalised squat ``s(t) = (1 - cos(2π t / T))² / 4`` and its first two derivatives.

    ``s`` goes 0 -> 1 -> 0 over one period; ``s``, ``ṡ`` and ``s̈`` are all 0 at t = 0 (the
    motion starts at rest with zero acceleration) and the profile is smooth and periodic::

        ṡ = ω (1 - cos u) sin u / 2
        s̈ = ω² (sin² u + cos u - cos² u) / 2,   u = ω t, ω = 2π / T

    Returns:
        (s [-], ṡ [1/s], s̈ [1/s²]).
    """
    w = 2.0 * math.pi / period
    u = w * t
    c, s = math.cos(u), math.sin(u)
    one_c = 1.0 - c
    return 0.25 * one_c * one_c, 0.5 * w * one_c * s, 0.5 * w * w * (s * s + c - c * c)


class SquatTrajectory:
    """The paper's squatting and raising motion.

    ``θ(t) = θ0 + depth · s(t)`` (see :func:`squat_profile`); joint j follows
    ``base_j + ratio_j · θ(t)``: by default ankle_pitch = θ, knee = -2θ, hip_pitch = θ and the
    rolls 0, which keeps the trunk upright above the ankle.

    Args:
        joint_names: order of the sampled vectors.
        theta0: crouch at t = 0 [rad] (the first pose).
        depth: added crouch at the bottom of the squat [rad].
        period: one squat down and up [s] (> 0).
        ratios: joint -> multiple of θ; others stay at ``base``.
        base: pose (n,) [rad] the pattern is added to; zeros by default.

    Raises:
        ConfigError: non-finite numbers, period <= 0, ``base`` of the wrong length.
        FrameNotFoundError: a ratio names a joint not in ``joint_names``.
    """

    def __init__(
        self,
        joint_names: Sequence[str] = ROBOT_JOINTS,
        theta0: float = 0.2,
        depth: float = 0.4,
        period: float = 5.0,
        ratios: Mapping[str, float] | None = None,
        base: Sequence[float] | None = None,
    ) -> None:
        self.joint_names = tuple(joint_names)
        n = len(self.joint_names)
        for name, value in (("theta0", theta0), ("depth", depth), ("period", period)):
            if not math.isfinite(float(value)):
                raise ConfigError(f"squat {name}={value} must be finite")
        if not float(period) > 0.0:
            raise ConfigError(f"squat period={period} must be > 0 s")
        self.theta0, self.depth, self.period = float(theta0), float(depth), float(period)
        ratios = dict(DEFAULT_SQUAT_RATIOS if ratios is None else ratios)
        self._ratio = np.zeros(n)
        for name, r in ratios.items():
            if name not in self.joint_names:
                raise FrameNotFoundError(name, self.joint_names)
            self._ratio[self.joint_names.index(name)] = float(r)
        self._base = np.zeros(n) if base is None else np.array(base, dtype=float)
        if self._base.shape != (n,) or not np.all(np.isfinite(self._base)):
            raise ConfigError(f"squat base={list(self._base)} must be {n} finite positions")
        self.ratios = {name: float(r) for name, r in ratios.items()}

    @property
    def initial_pose(self) -> np.ndarray:
        """q_r(0) (n,) [rad]: where the motion starts, at rest."""
        return self._base + self._ratio * self.theta0

    def theta(self, t: float) -> tuple[float, float, float]:
        """(θ [rad], θ̇ [rad/s], θ̈ [rad/s²]) at ``t`` [s]."""
        s, ds, dds = squat_profile(t, self.period)
        return self.theta0 + self.depth * s, self.depth * ds, self.depth * dds

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_r, v_r, a_r), each (n,), at ``t`` [s]."""
        th, dth, ddth = self.theta(t)
        r = self._ratio
        return self._base + r * th, r * dth, r * ddth


class HoldPose:
    """A constant reference: ``q_r = q``, ``v_r = a_r = 0``.

    Args:
        q: the pose (n,) [rad].
        joint_names: order of ``q``; defaults to the package's.
    """

    def __init__(self, q: Sequence[float], joint_names: Sequence[str] = ROBOT_JOINTS) -> None:
        self.joint_names = tuple(joint_names)
        self._q = np.array(q, dtype=float)
        if self._q.shape != (len(self.joint_names),) or not np.all(np.isfinite(self._q)):
            raise ConfigError(
                f"hold pose {list(self._q)} must be {len(self.joint_names)} finite positions"
            )
        self._zero = np.zeros(len(self.joint_names))

    @property
    def initial_pose(self) -> np.ndarray:
        """The held pose (n,) [rad]."""
        return self._q.copy()

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, 0, 0), fresh arrays."""
        return self._q.copy(), self._zero.copy(), self._zero.copy()
