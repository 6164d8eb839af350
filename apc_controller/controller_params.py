"""The controller's ROS parameter table: names, types, defaults, ranges, the fields they set.

The names of ``config/controller.yaml`` (nested groups there become dotted names:
``apc.method``, ``trajectory.period``), as `msg_tools.params.ParamSpec` s: the controller node
declares them through `msg_tools.ros_params.declare_all` like every node, and
`config_from_params` / `config_to_params` (offline scenarios, the sweep) map them to the
config fields here. No rclpy: the core and the scenario use this table too.

Messages of `ControllerConfig` validation name the parameter, not the field
(``apc.method='newton' must be one of ...``, not ``apc_method=...``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from apc_controller.controller_config import (
    BALANCE_METHODS,
    MODES,
    TRAJECTORIES,
    ZMP_SOURCES,
    ControllerConfig,
)
from apc_controller.disturbance import ESTIMATE_REFERENCES
from apc_controller.projection import METHODS
from apc_controller.zmp_qp import QP_WEIGHTS
from msg_tools.errors import ConfigError
from msg_tools.params import DOUBLE_ARRAY, ParamSpec, flatten_params

__all__ = [
    "PARAMETERS",
    "config_from_params",
    "config_to_params",
    "flatten_params",
    "parameter_name",
]

_D = ControllerConfig()  # the defaults (the paper's)
_POSITIVE = (0.0, math.inf)


def _spec(name: str, field: str, description: str, **kw: Any) -> ParamSpec:
    value = getattr(_D, field)
    return ParamSpec(name, value, description, field=field, **kw)


#: The controller's ROS parameters (the names of config/controller.yaml), in declaration order.
PARAMETERS: tuple[ParamSpec, ...] = (
    _spec("joints", "joints", "joint order of every vector", read_only=True),
    _spec("kp", "kp", "position gains K_P per joint [1/s²]", range=_POSITIVE, repeat_scalar=True),
    _spec("kd", "kd", "velocity gains K_D per joint [1/s]", range=_POSITIVE, repeat_scalar=True),
    _spec("effort_limits", "effort_limits", "torque limits [N·m]", range=_POSITIVE,
          repeat_scalar=True),
    _spec("support_polygon", "support_polygon",
          "support polygon vertices x0, y0, x1, y1, ... counter-clockwise, sole frame [m]"),
    _spec("support_margin", "support_margin", "polygon shrink margin [m]", range=_POSITIVE),
    _spec("mode", "mode", "apc (the paper) or id (baseline)", choices=MODES),
    _spec("zmp_source", "zmp_source", "measured ZMP from", choices=ZMP_SOURCES, read_only=True),
    _spec("min_normal_force", "min_normal_force", "no ZMP below this fz [N]", range=_POSITIVE),
    _spec("apc.method", "apc_method", "projection", choices=tuple(METHODS)),
    _spec("apc.qp_weight", "apc_qp_weight", "qp: cost weight W, identity or inertia (D(q))",
          choices=QP_WEIGHTS),
    _spec("apc.friction_coefficient", "friction_coefficient",
          "qp: friction pyramid coefficient μ [-]", range=(0.0, 10.0)),
    _spec("apc.use_disturbance_estimate", "use_disturbance_estimate",
          "add the estimated foot-wrench error to the ZMP-plane"),
    _spec("apc.estimate_cutoff_hz", "estimate_cutoff_hz",
          "disturbance estimate: first-order low-pass cutoff [Hz]", range=(0.0, 1000.0)),
    _spec("apc.estimate_reference", "estimate_reference",
          "disturbance estimate: predicted from the commanded or the measured q̈",
          choices=ESTIMATE_REFERENCES),
    _spec("balance.method", "balance",
          "none (the paper) or mpc (a plan for balance once a push is measured; lockstep)",
          choices=BALANCE_METHODS),
    _spec("trajectory.type", "trajectory", "reference", choices=TRAJECTORIES),
    _spec("trajectory.theta0", "squat_theta0", "squat: first crouch θ0 [rad]"),
    _spec("trajectory.depth", "squat_depth", "squat: added crouch [rad]"),
    _spec("trajectory.period", "squat_period", "squat: period [s]", range=_POSITIVE),
    _spec("trajectory.squat_joints", "squat_joints", "squat: joints that move"),
    _spec("trajectory.squat_ratios", "squat_ratios", "squat: multiple of θ per squat joint [-]"),
    _spec("trajectory.hold_pose", "hold_pose", "hold: pose [rad]; empty = the squat's first pose",
          type_=DOUBLE_ARRAY),
    _spec("urdf_path", "urdf_path", "robot description; empty = package URDF", read_only=True),
    _spec("foot_link", "foot_link", "link fixed to the ground (URDF root)", read_only=True),
    _spec("ankle_sensor_joint", "ankle_sensor_joint",
          "joint whose child frame carries the ankle F/T sensor", read_only=True),
)
_BY_NAME = {spec.name: spec for spec in PARAMETERS}
_BY_FIELD = {spec.field: spec for spec in PARAMETERS}
_FIELD_AT_START = re.compile(r"^(\w+)")


def parameter_name(field: str) -> str:
    """The ROS parameter name of a ControllerConfig field (``apc_method`` -> ``apc.method``)."""
    spec = _BY_FIELD.get(field)
    return spec.name if spec is not None else field


def config_from_params(params: Mapping[str, Any]) -> ControllerConfig:
    """A ControllerConfig from ROS-style parameters (nested groups allowed).

    Missing names keep their defaults.

    Raises:
        ConfigError: an unknown name (the message lists the valid ones) or a bad value (the
            message names the parameter, e.g. ``apc.method='newton' must be one of [...]``).
    """
    flat = flatten_params(params)
    unknown = sorted(set(flat) - set(_BY_NAME))
    if unknown:
        raise ConfigError(
            f"unknown controller parameter(s) {', '.join(unknown)}; valid: {', '.join(_BY_NAME)}"
        )
    kwargs: dict[str, Any] = {}
    for name, value in flat.items():
        if isinstance(value, list):
            value = tuple(value)
        kwargs[_BY_NAME[name].field] = value
    try:
        return ControllerConfig(**kwargs)
    except ConfigError as exc:
        message = str(exc)
        renamed = _FIELD_AT_START.sub(lambda m: parameter_name(m.group(1)), message, count=1)
        if renamed == message:
            raise
        raise ConfigError(renamed) from exc


def config_to_params(config: ControllerConfig) -> dict[str, Any]:
    """Flat ROS parameters (lists for arrays); ``config_from_params`` of it round-trips."""
    out: dict[str, Any] = {}
    for f in fields(config):
        value = getattr(config, f.name)
        out[_BY_FIELD[f.name].name] = list(value) if isinstance(value, tuple) else value
    return out
