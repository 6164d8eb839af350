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

**Ankle torque limits** (:func:`ankle_torque_region`): a real ankle can hold the CoP only as
far as its effort limits allow, which the sole-only bound ignores. For the LIP with its CoP at
``p`` (the COM at its pre-push position ``c``), the ground reaction is
``f = (m ω² (c - p), m g)`` at ``p``; an ankle joint ``j`` (origin ``o_j``, axis ``a_j``) carries
the moment of everything on the foot side of it, the ground reaction and the foot's weight::

    τ_j(p) = a_j · [ (p - o_j) × f(p) + (c_f - o_j) × m_f g ]        |τ_j(p)| <= τ_max,j

affine in ``p`` (the ``p × p`` term vanishes), so each limit is a pair of half-planes. The
torque-limited bound (``force_torque``) takes ``d(u)`` to the boundary of the sole intersected
with them. The ankle joints are those between the foot and the first link carrying >= 1 % of
the mass (``ankle_roll`` and ``ankle_pitch`` here; the 1 g link between them is neglected). With
Table 1's 2 N·m the ankle pitch, not the sole's toe, limits forward pushes.

Units: m, s, kg, N. Frames: the sole frame (z up, = world while the foot is flat).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from apc_controller.controller_config import ControllerConfig
from apc_controller.model import LegModel
from apc_controller.polygon import SupportPolygon
from msg_tools.errors import ConfigError

__all__ = [
    "AnkleTorqueRegion",
    "CapturePointBound",
    "ankle_joints",
    "ankle_torque_region",
    "ankle_torques",
    "capture_point_bound",
    "distance_in_halfplanes",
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


def distance_in_halfplanes(
    normals: np.ndarray, offsets: np.ndarray, origin: Sequence[float], direction: Sequence[float]
) -> float:
    """Distance [m] from ``origin`` along unit ``direction`` to the boundary of ``{p: N p <= o}``.

    ``inf`` if no half-plane faces the direction (an unbounded region that way).
    """
    u = np.asarray(direction, dtype=float)
    c = np.asarray(origin, dtype=float)[:2]
    along = normals @ u
    gap = offsets - normals @ c
    hits = [gap[i] / along[i] for i in range(len(along)) if along[i] > 1e-12]
    return float(min(hits)) if hits else math.inf


def ankle_joints(model: LegModel, mass_fraction: float = 0.01) -> tuple[str, ...]:
    """The joints between the foot and the first link with >= ``mass_fraction`` of the mass.

    Follows the chain from the foot while it does not branch; in the model's joint names.
    """
    pm = model.model
    chain: list[str] = []
    current = 0
    while True:
        children = [j for j in range(1, pm.njoints) if pm.parents[j] == current]
        if len(children) != 1:
            break
        current = children[0]
        chain.append(pm.names[current])
        if pm.inertias[current].mass >= mass_fraction * model.total_mass:
            break
    return tuple(chain)


def ankle_torques(
    model: LegModel, cop: Sequence[float], force: Sequence[float], joints: Sequence[str]
) -> np.ndarray:
    """Torques (k,) [N·m] about ``joints`` of the ground force and the foot's weight.

    What each joint carries with the foot at rest and a ground force ``force`` (3,) [N] acting
    at ``cop`` (2,) [m] on the sole (no free moment), in the pose of the model's last update:
    ``a_j · [(p - o_j) × f + (c_f - o_j) × m_f g]``. Links between the foot and a joint other
    than the foot are left out (the 1 g ``ankle_link`` here).
    """
    p3 = np.array([cop[0], cop[1], 0.0])
    f = np.asarray(force, dtype=float)
    weight = model.foot_mass * model.gravity
    out = np.empty(len(joints))
    for k, name in enumerate(joints):
        origin, axis = model.joint_axis(name)
        out[k] = axis @ (np.cross(p3 - origin, f) + np.cross(model.foot_com - origin, weight))
    return out


@dataclass(frozen=True)
class AnkleTorqueRegion:
    """CoPs the ankle joints can hold for a LIP at ``com``: ``normals @ p <= offsets``.

    Attributes:
        joints: the ankle joints, one pair of rows each (``+τ <= τ_max``, ``-τ <= τ_max``).
        normals: (2k, 2) row normals [N·m/m].
        offsets: (2k,) [N·m].
        torque_at_com: (k,) τ_j with the CoP under the COM (no horizontal force) [N·m].
        limits: (k,) τ_max,j [N·m].
    """

    joints: tuple[str, ...]
    normals: np.ndarray
    offsets: np.ndarray
    torque_at_com: np.ndarray
    limits: np.ndarray


def ankle_torque_region(
    model: LegModel,
    q: Sequence[float],
    omega: float,
    effort_limits: Sequence[float] | None = None,
    joints: Sequence[str] | None = None,
) -> AnkleTorqueRegion:
    """The half-planes of ``|τ_j(p)| <= τ_max,j`` for the LIP at rest in pose ``q``.

    Args:
        model: the robot (updated here at ``q``, zero velocity).
        q: joint positions (n,) [rad], model order.
        omega: LIP frequency [1/s] (sets the horizontal force ``m ω² (c - p)``).
        effort_limits: (n,) [N·m] in model order (default: the URDF's).
        joints: the ankle joints (default: :func:`ankle_joints`).
    """
    q = np.asarray(q, dtype=float)
    model.update(q, np.zeros_like(q))
    limits_all = np.broadcast_to(np.asarray(
        model.effort_limits if effort_limits is None else effort_limits, dtype=float
    ), (model.nv,))
    names = tuple(joints) if joints is not None else ankle_joints(model)
    m = model.total_mass
    c = model.total_com()
    names = tuple(n for n in names if np.any(model.joint_axis(n)[1]))  # prismatic: no moment
    k_xy = m * omega**2

    def tau(p: np.ndarray) -> np.ndarray:
        force = np.array([k_xy * (c[0] - p[0]), k_xy * (c[1] - p[1]), -m * model.gravity[2]])
        return ankle_torques(model, p, force, names)

    t0 = tau(np.zeros(2))
    grad = np.column_stack([tau(np.array([1.0, 0.0])) - t0, tau(np.array([0.0, 1.0])) - t0])
    limits = np.array([limits_all[model.joint_names.index(n)] for n in names])
    normals = np.empty((2 * len(names), 2))
    offsets = np.empty(2 * len(names))
    normals[0::2], normals[1::2] = grad, -grad  # +τ <= τ_max, -τ <= τ_max
    offsets[0::2], offsets[1::2] = limits - t0, limits + t0
    # Under the COM the LIP's ground force is vertical: the static ankle torque.
    at_com = t0 + grad @ c[:2]
    return AnkleTorqueRegion(
        joints=names, normals=normals, offsets=offsets, torque_at_com=at_com, limits=limits
    )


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
        distance_torque: d(u) [m] to the sole cut by the ankle torque limits.
        force_torque: impulse bound with ``distance_torque`` [N].
        limited_by: what ``distance_torque`` stops at: ``sole`` or an ankle joint's name.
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
    distance_torque: float
    force_torque: float
    limited_by: str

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
    effort_limits: Sequence[float] | None = None,
) -> CapturePointBound:
    """The bound for a push along ``angle`` [rad] with the robot at rest in pose ``q``.

    Args:
        model: the robot (its total mass and COM, the foot included, from Pinocchio + URDF).
        q: joint positions (n,) [rad] in the model's joint order.
        polygon: the sole (support polygon, sole frame).
        angle: push direction [rad] from +x towards +y.
        duration: push duration T [s] (> 0).
        effort_limits: (n,) [N·m], model order, for ``force_torque`` (default: the URDF's).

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
    region = ankle_torque_region(model, q, omega, effort_limits)
    d_torque, limited_by = d, "sole"
    for k, name in enumerate(region.joints):
        rows = slice(2 * k, 2 * k + 2)
        d_j = distance_in_halfplanes(region.normals[rows], region.offsets[rows], com[:2], u)
        if d_j < d_torque:
            d_torque, limited_by = d_j, name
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
        distance_torque=d_torque,
        force_torque=impulse_force_bound(m, omega, d_torque, duration),
        limited_by=limited_by,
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
    limits = config.effort_limits
    return [capture_point_bound(model, q_r, sole, a, duration, limits) for a in angles]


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
