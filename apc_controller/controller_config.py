"""`ControllerConfig`: the controller's settings (defaults: the paper's), validated once at
construction, with the names of its choices (`MODES`, `ZMP_SOURCES`, `TRAJECTORIES`) and the
paper's support area. What `ApcController` (:mod:`apc_controller.controller`) is built from;
the ROS parameter names are in :mod:`apc_controller.controller_params`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from apc_controller.disturbance import ESTIMATE_REFERENCES
from apc_controller.model import LegModel
from apc_controller.polygon import SupportPolygon
from apc_controller.projection import METHODS
from apc_controller.trajectory import (
    DEFAULT_SQUAT_RATIOS,
    HoldPose,
    SquatTrajectory,
    Trajectory,
)
from apc_controller.zmp_qp import QP_WEIGHTS
from msg_tools.errors import ConfigError, FrameNotFoundError
from msg_tools.paths import ROBOT_JOINTS

MODES = ("apc", "id")
ZMP_SOURCES = ("foot_wrench", "ankle_sensor")
TRAJECTORIES = ("squat", "hold")
#: ``balance``: ``none`` (the paper: the projection alone) or ``mpc``
#: (:mod:`apc_controller.balance_mpc`: a plan for balance once a push is measured).
BALANCE_METHODS = ("none", "mpc")
#: The paper's support area (Eq. 22): x in [-0.05, 0.10], y in [-0.05, 0.05] [m], CCW.
PAPER_POLYGON: tuple[float, ...] = (-0.05, -0.05, 0.10, -0.05, 0.10, 0.05, -0.05, 0.05)


# -- configuration -----------------------------------------------------------------------------


def _finite(name: str, value: object) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name}={value!r} must be a number") from exc
    if not math.isfinite(x):
        raise ConfigError(f"{name}={x} must be finite")
    return x


@dataclass(frozen=True)
class ControllerConfig:
    """Controller settings (defaults: the paper's). Validated at construction.

    Attributes:
        joints: joint order of every vector in and out.
        kp: K_P per joint [1/s²] (> 0); a single number is used for every joint (the default
            50 is, whatever the number of joints).
        kd: K_D per joint [1/s] (>= 0); likewise (default 20).
        effort_limits: |τ| limit per joint [N·m] (> 0); likewise (default 2).
        support_polygon: vertices ``x0, y0, x1, y1, ...`` [m], counter-clockwise, sole frame.
        support_margin: the polygon is shrunk by this [m] (>= 0) before use.
        mode: ``apc`` (projection on) or ``id`` (inverse dynamics + PD only).
        zmp_source: the measured ZMP from ``foot_wrench`` (ground reaction) or
            ``ankle_sensor`` (F/T sensor, corrected for the foot's weight and the height).
        min_normal_force: below this normal force [N] (> 0) there is no ZMP.
        apc_method: projection method (``orthogonal``: the paper's Eq. 18-21; ``scaled``,
            ``inertia_weighted``, ``qp``: see the module docstring).
        apc_qp_weight: ``qp`` cost weight W: ``identity`` or ``inertia`` (W = D(q)).
        friction_coefficient: ``qp`` friction pyramid μ [-] (> 0; the simulator's is 0.8).
        use_disturbance_estimate: add the low-passed foot-wrench error to the ZMP-plane.
        estimate_cutoff_hz: its low-pass cutoff [Hz] (> 0, <= 1000).
        estimate_reference: ``commanded`` or ``measured`` q̈ for the prediction
            (:mod:`apc_controller.disturbance`).
        balance: ``none`` or ``mpc`` (:data:`BALANCE_METHODS`): with ``mpc`` a measured push
            hands the torques to :class:`~apc_controller.balance_mpc.BalanceMpc` until the
            robot is back on its reference (its replans take 30-80 ms: lockstep or offline).
        trajectory: ``squat`` or ``hold``.
        squat_theta0, squat_depth, squat_period: θ(t) = θ0 + depth s(t) [rad], period [s].
        squat_joints, squat_ratios: joint j follows ratio_j θ(t); other joints stay at 0.
        hold_pose: ``hold`` pose [rad]; empty = the squat's first pose.
        urdf_path: robot description (``""``: the package's URDF).
        foot_link: the link on the ground (the URDF root).
        ankle_sensor_joint: the F/T sensor sits at this joint's child frame (``ankle_sensor``).

    Raises:
        ConfigError: a value is out of range; the message names field, value and bound.
    """

    joints: tuple[str, ...] = ROBOT_JOINTS
    kp: tuple[float, ...] | float = 50.0
    kd: tuple[float, ...] | float = 20.0
    effort_limits: tuple[float, ...] | float = 2.0
    support_polygon: tuple[float, ...] = PAPER_POLYGON
    support_margin: float = 0.0
    mode: str = "apc"
    zmp_source: str = "foot_wrench"
    min_normal_force: float = 1.0
    apc_method: str = "orthogonal"
    apc_qp_weight: str = "identity"
    friction_coefficient: float = 0.8
    use_disturbance_estimate: bool = False
    estimate_cutoff_hz: float = 20.0
    estimate_reference: str = "commanded"
    balance: str = "none"
    trajectory: str = "squat"
    squat_theta0: float = 0.2
    squat_depth: float = 0.4
    squat_period: float = 5.0
    squat_joints: tuple[str, ...] = tuple(DEFAULT_SQUAT_RATIOS)
    squat_ratios: tuple[float, ...] = tuple(DEFAULT_SQUAT_RATIOS.values())
    hold_pose: tuple[float, ...] = ()
    urdf_path: str = ""
    foot_link: str = "foot"
    ankle_sensor_joint: str = "ankle_roll"

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        joints = self.joints
        if isinstance(joints, str) or not all(isinstance(j, str) and j for j in joints):
            raise ConfigError(f"joints={joints!r} must be a list of joint names")
        joints = tuple(joints)
        if not joints or len(set(joints)) != len(joints):
            raise ConfigError(f"joints={list(joints)} must be non-empty without duplicates")
        set_(self, "joints", joints)
        n = len(joints)
        for name, low, strict in (
            ("kp", 0.0, True),
            ("kd", 0.0, False),
            ("effort_limits", 0.0, True),
        ):
            value = getattr(self, name)
            values = [value] * n if isinstance(value, (int, float)) else list(value)
            if len(values) != n:
                raise ConfigError(f"{name} has {len(values)} values, must have {n} (one per joint)")
            out = []
            for i, x in enumerate(values):
                x = _finite(f"{name}[{i}]", x)
                if (x <= low) if strict else (x < low):
                    raise ConfigError(f"{name}[{i}]={x} must be {'>' if strict else '>='} {low}")
                out.append(x)
            set_(self, name, tuple(out))
        set_(
            self,
            "support_polygon",
            tuple(_finite("support_polygon", x) for x in self.support_polygon),
        )
        set_(self, "support_margin", _finite("support_margin", self.support_margin))
        if self.support_margin < 0.0:
            raise ConfigError(f"support_margin={self.support_margin} must be >= 0")
        try:
            polygon = SupportPolygon.from_flat(self.support_polygon)
        except ConfigError as exc:
            raise ConfigError(f"support_polygon={list(self.support_polygon)}: {exc}") from exc
        try:
            polygon.shrink(self.support_margin)
        except ConfigError as exc:
            raise ConfigError(f"support_margin={self.support_margin}: {exc}") from exc
        for name, choices in (
            ("mode", MODES),
            ("zmp_source", ZMP_SOURCES),
            ("apc_method", tuple(METHODS)),
            ("apc_qp_weight", QP_WEIGHTS),
            ("estimate_reference", ESTIMATE_REFERENCES),
            ("balance", BALANCE_METHODS),
            ("trajectory", TRAJECTORIES),
        ):
            if getattr(self, name) not in choices:
                raise ConfigError(f"{name}={getattr(self, name)!r} must be one of {list(choices)}")
        set_(self, "min_normal_force", _finite("min_normal_force", self.min_normal_force))
        if self.min_normal_force <= 0.0:
            raise ConfigError(f"min_normal_force={self.min_normal_force} must be > 0")
        for name, high in (("friction_coefficient", 10.0), ("estimate_cutoff_hz", 1000.0)):
            set_(self, name, _finite(name, getattr(self, name)))
            if not 0.0 < getattr(self, name) <= high:
                raise ConfigError(f"{name}={getattr(self, name)} must be > 0 and <= {high}")
        flag = self.use_disturbance_estimate
        if not isinstance(flag, (bool, np.bool_)):
            raise ConfigError(f"use_disturbance_estimate={flag!r} must be true or false")
        set_(self, "use_disturbance_estimate", bool(flag))
        for name in ("squat_theta0", "squat_depth", "squat_period"):
            set_(self, name, _finite(name, getattr(self, name)))
        if self.squat_period <= 0.0:
            raise ConfigError(f"squat_period={self.squat_period} must be > 0")
        set_(self, "squat_joints", tuple(str(j) for j in self.squat_joints))
        set_(self, "squat_ratios", tuple(_finite("squat_ratios", r) for r in self.squat_ratios))
        if len(self.squat_joints) != len(self.squat_ratios):
            raise ConfigError(
                f"squat_ratios has {len(self.squat_ratios)} values, must have "
                f"{len(self.squat_joints)} (one per squat_joints entry)"
            )
        for j in self.squat_joints:
            if j not in joints:
                raise ConfigError(f"squat_joints: {FrameNotFoundError(j, joints)}")
        set_(self, "hold_pose", tuple(_finite("hold_pose", x) for x in self.hold_pose))
        if self.hold_pose and len(self.hold_pose) != n:
            raise ConfigError(f"hold_pose has {len(self.hold_pose)} values, must have 0 or {n}")
        set_(self, "urdf_path", str(self.urdf_path))
        if self.urdf_path and not Path(self.urdf_path).is_file():
            raise ConfigError(f"urdf_path='{self.urdf_path}' is not a file")
        for name in ("foot_link", "ankle_sensor_joint"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ConfigError(f"{name}={getattr(self, name)!r} must be a non-empty name")

    # -- derived objects ----------------------------------------------------------------------

    def polygon(self) -> SupportPolygon:
        """The support polygon the controller uses (shrunk by ``support_margin``)."""
        return SupportPolygon.from_flat(self.support_polygon).shrink(self.support_margin)

    def make_trajectory(self) -> Trajectory:
        """The reference trajectory of this configuration."""
        squat = SquatTrajectory(
            self.joints,
            self.squat_theta0,
            self.squat_depth,
            self.squat_period,
            dict(zip(self.squat_joints, self.squat_ratios, strict=True)),
        )
        if self.trajectory == "squat":
            return squat
        pose = self.hold_pose if self.hold_pose else tuple(squat.initial_pose)
        return HoldPose(pose, self.joints)

    def make_model(self) -> LegModel:
        """A LegModel of ``urdf_path`` with this joint order."""
        return LegModel(self.urdf_path or None, self.foot_link, self.joints)


# -- per-step data -----------------------------------------------------------------------------
