"""Capture-point bound: the largest push a linear inverted pendulum (LIP) could take.

The analytic reference of the push-recovery map (``apc_sweep``). The robot is replaced by a LIP
of its total mass ``m`` (foot included) whose centre of mass ``c`` moves at the constant height
``z_c`` of the robot's COM at the phase's reference pose; its centre of pressure (CoP) ``p`` may
be anywhere in the sole (the support polygon). A horizontal push ``F u`` (``u`` a unit vector)
acts on it for ``T`` seconds.

Derivation (horizontal plane, ``ω = sqrt(g / z_c)``)::

    c̈ = ω² (c - p) + F u / m                      (LIP with an external force)
    ξ = c + ċ / ω                                  (capture point)
    ξ̇ = ω (ξ - p) + F u / (m ω)                    (first order: ξ diverges away from p)

The pendulum can come to rest with its CoP inside the polygon iff ξ is inside the polygon (the
capture region of a LIP without stepping is the support polygon itself). The robot starts at
rest (``ċ = 0``, so ``ξ(0) = c``; the reference COM velocity of the squat is neglected: it
moves ξ by ``|ċ_ref| / ω`` < 2 mm here, reported by the sweep). With ``d(u)`` the distance from
the COM's ground projection to the polygon boundary along ``u``:

* **impulse** (the default bound, :func:`impulse_force_bound`): the push is an impulse ``F T``
  (the COM displacement during the push neglected), ``Δv = F T / m`` and
  ``ξ⁺ = c + F T / (m ω) u``; ξ⁺ stays inside iff ``F ≤ F_max = m ω d(u) / T``.
* **finite** (:func:`finite_push_force_bound`): the push lasts ``T`` and the CoP sits on the
  boundary point ``b = c + d u`` from the first instant (the best a LIP can do; the COM
  displacement during the push included). With ``e = (ξ - b)·u``, ``e(0) = -d``,
  ``ė = ω e + F / (m ω)``, so ``e(T) = -d e^{ωT} + F (e^{ωT} - 1) / (m ω²) ≤ 0`` iff
  ``F ≤ m ω² d / (1 - e^{-ωT})``. It tends to the impulse bound as ``ωT → 0`` and is larger
  by ``ωT / (1 - e^{-ωT})`` (≈ 1.5 for this leg, ``ωT ≈ 0.94``).

Units: m, s, kg, N. Frames: the sole frame (z up, = world while the foot is flat).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from apc_controller.controller import ControllerConfig
from apc_controller.errors import ConfigError
from apc_controller.model import LegModel
from apc_controller.polygon import SupportPolygon

__all__ = [
    "CapturePointBound",
    "capture_point_bound",
    "distance_to_boundary",
    "finite_push_force_bound",
    "impulse_force_bound",
    "lip_omega",
    "phase_bounds",
    "reference_com_velocity",
    "unit_direction",
]

DEFAULT_PUSH_DURATION = 0.125  # [s] the paper's push


def lip_omega(com_height: float, gravity: float = 9.81) -> float:
    """Natural frequency ``ω = sqrt(g / z_c)`` [1/s] of a LIP of height ``com_height`` [m].

    Raises:
        ConfigError: a height or gravity that is not > 0.
    """
    if not (math.isfinite(com_height) and com_height > 0.0):
        raise ConfigError(f"com_height={com_height} m must be > 0")
    if not (math.isfinite(gravity) and gravity > 0.0):
        raise ConfigError(f"gravity={gravity} m/s² must be > 0")
    return math.sqrt(gravity / com_height)


def unit_direction(angle: float) -> np.ndarray:
    """``(cos a, sin a)`` for an angle [rad] from +x towards +y (0 = forward, π/2 = left)."""
    return np.array([math.cos(angle), math.sin(angle)])


def distance_to_boundary(
    polygon: SupportPolygon, origin: Sequence[float], direction: Sequence[float]
) -> float:
    """Distance [m] from ``origin`` along the ray ``origin + s u`` to the polygon's boundary.

    For a convex polygon with edges ``n_i·p = b_i`` (outward ``n_i``) the ray leaves through the
    first edge it meets: ``d = min_{n_i·u > 0} (b_i - n_i·origin) / (n_i·u)``. Negative if
    ``origin`` is outside the polygon on that side.

    Args:
        polygon: the support polygon (sole frame).
        origin: (2,) [m] start of the ray.
        direction: (2,) direction (normalised here).

    Raises:
        ConfigError: a zero or non-finite direction.
    """
    u = np.asarray(direction, dtype=float)
    norm = float(np.hypot(u[0], u[1]))
    if not (math.isfinite(norm) and norm > 0.0):
        raise ConfigError(f"direction={list(u)} must be a non-zero finite 2-vector")
    u = u / norm
    c = np.asarray(origin, dtype=float)[:2]
    normals, offsets = polygon.edges
    along = normals @ u
    gap = offsets - normals @ c
    hits = [gap[i] / along[i] for i in range(len(along)) if along[i] > 1e-12]
    # A bounded convex polygon always has an edge facing any direction.
    return float(min(hits))


def impulse_force_bound(mass: float, omega: float, distance: float, duration: float) -> float:
    """``F_max = m ω d / T`` [N]: the push as an impulse, ξ⁺ = c + F T / (m ω) on the boundary.

    Zero when ``distance <= 0`` (the COM projection already at or outside the boundary).
    """
    return max(0.0, mass * omega * distance / duration)


def finite_push_force_bound(
    mass: float, omega: float, distance: float, duration: float
) -> float:
    """``F_max = m ω² d / (1 - e^{-ωT})`` [N]: a push of duration T, CoP on the boundary."""
    return max(0.0, mass * omega * omega * distance / -math.expm1(-omega * duration))


@dataclass(frozen=True)
class CapturePointBound:
    """The capture-point bound of one direction and pose.

    Attributes:
        angle: push direction [rad] from +x towards +y.
        direction: (ux, uy) unit vector.
        mass: total mass of the robot [kg] (foot included).
        com: (x, y, z) whole-robot COM [m], sole frame.
        com_height: z_c [m].
        omega: ω = sqrt(g / z_c) [1/s].
        duration: push duration T [s].
        distance: d(u) [m], COM projection to the polygon boundary along u.
        force: impulse bound m ω d / T [N] (the reference the sweep reports fractions of).
        force_finite: finite-duration bound m ω² d / (1 - e^{-ωT}) [N].
    """

    angle: float
    direction: tuple[float, float]
    mass: float
    com: tuple[float, float, float]
    com_height: float
    omega: float
    duration: float
    distance: float
    force: float
    force_finite: float

    def to_dict(self) -> dict[str, object]:
        out = asdict(self)
        out["angle_deg"] = math.degrees(self.angle)
        return out


def capture_point_bound(
    model: LegModel,
    q: Sequence[float],
    polygon: SupportPolygon,
    angle: float,
    duration: float = DEFAULT_PUSH_DURATION,
) -> CapturePointBound:
    """The bound for a push along ``angle`` [rad] with the robot at rest in pose ``q``.

    Args:
        model: the robot (its total mass and COM, the foot included, from Pinocchio + URDF).
        q: joint positions (n,) [rad] in the model's joint order.
        polygon: the sole (support polygon, sole frame).
        angle: push direction [rad] from +x towards +y.
        duration: push duration T [s] (> 0).

    Raises:
        ConfigError: a duration that is not > 0, a COM at or below the ground.
    """
    if not (math.isfinite(duration) and duration > 0.0):
        raise ConfigError(f"duration={duration} s must be > 0")
    q = np.asarray(q, dtype=float)
    model.update(q, np.zeros_like(q))
    com = model.total_com()
    g = float(np.linalg.norm(model.gravity))
    omega = lip_omega(float(com[2]), g)
    u = unit_direction(angle)
    d = distance_to_boundary(polygon, com[:2], u)
    m = model.total_mass
    return CapturePointBound(
        angle=float(angle),
        direction=(float(u[0]), float(u[1])),
        mass=float(m),
        com=(float(com[0]), float(com[1]), float(com[2])),
        com_height=float(com[2]),
        omega=omega,
        duration=float(duration),
        distance=d,
        force=impulse_force_bound(m, omega, d, duration),
        force_finite=finite_push_force_bound(m, omega, d, duration),
    )


def phase_bounds(
    config: ControllerConfig,
    time: float,
    angles: Sequence[float],
    duration: float = DEFAULT_PUSH_DURATION,
    model: LegModel | None = None,
) -> list[CapturePointBound]:
    """Bounds of each direction at the reference pose ``q_r(time)`` of ``config``'s trajectory.

    The polygon is the configured sole (``support_polygon``, without the controller's margin).

    Args:
        config: controller settings (URDF, joints, trajectory, support polygon).
        time: sim time of the push [s].
        angles: push directions [rad].
        duration: push duration [s].
        model: a LegModel to reuse (built from ``config`` if None).
    """
    model = model if model is not None else config.make_model()
    q_r, _, _ = config.make_trajectory().sample(time)
    sole = SupportPolygon.from_flat(config.support_polygon)
    return [capture_point_bound(model, q_r, sole, a, duration) for a in angles]


def reference_com_velocity(
    config: ControllerConfig, time: float, model: LegModel | None = None
) -> np.ndarray:
    """Horizontal velocity (2,) [m/s] of the whole COM along the reference at ``time``.

    The bound neglects it (the robot is taken at rest); ``|v| / ω`` is how far it would move ξ.
    """
    model = model if model is not None else config.make_model()
    q_r, v_r, _ = config.make_trajectory().sample(time)
    model.update(q_r, v_r)
    momentum = model.centroidal_map[:3] @ v_r  # moving part; the foot is at rest
    return np.array(momentum[:2]) / model.total_mass
