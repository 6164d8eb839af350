"""Scenario: one YAML file (ROS 2 params format) -> simulator and controller configs + pushes.

The same file is given to every node with ``--params-file`` and read here for offline runs::

    sim:
      ros__parameters: {time_step: 0.001, ...}          # SimConfig fields (+ sim node options)
    apc_controller:
      ros__parameters: {mode: apc, kp: [...], ...}      # controller_params.PARAMETERS names
    disturbance:
      ros__parameters:
        schedule:                                       # ros2_controllers-style list
          names: [dist1, dist2]
          dist1: {link: trunk, force: [2.0, 0.0, 0.0], offset: [0.0, 0.0, 0.0],
                  start: 2.5, duration: 0.125}
          dist2: {...}
    bringup:
      ros__parameters: {duration: 10.0}                 # sim time to run [s]

Parameters that only the ROS nodes use (lockstep timeouts, ``use_sim_time`` ...) are accepted
and ignored here (:data:`NODE_ONLY_PARAMETERS`); any other unknown name is an error.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from apc_controller.controller_config import ControllerConfig
from apc_controller.controller_params import config_from_params
from msg_tools.errors import ConfigError
from msg_tools.params import flatten_params
from sim_bridge.push import Push, pushes_from_schedule
from sim_bridge.simulator import SimConfig

__all__ = ["NODE_ONLY_PARAMETERS", "Scenario", "load_scenario", "read_document", "section"]

#: Names each node reads besides its core config (kept in sync with the nodes by a test).
NODE_ONLY_PARAMETERS: dict[str, frozenset[str]] = {
    "sim": frozenset(
        {"mode", "command_timeout", "answer_window", "start_paused", "timeout_torque",
         "damping", "pause_at", "clock_rate", "foot_pose_rate", "publish_ankle_wrench",
         "realtime_priority", "cpu", "cpu_wakeup_latency", "use_sim_time"}
    ),
    "apc_controller": frozenset(
        {"state_timeout", "fall_tilt_deg", "fall_damping", "wrench_timeout", "explain_period",
         "realtime_priority", "cpu", "cpu_wakeup_latency", "use_sim_time",
         "input_reconnect_after"}
    ),
}
DEFAULT_DURATION = 10.0  # [s]


def section(doc: Mapping[str, Any], node: str) -> dict[str, Any]:
    """The flat ``ros__parameters`` of ``node`` (empty if the section is absent)."""
    entry = doc.get(node)
    if entry is None:
        return {}
    if not isinstance(entry, Mapping) or not isinstance(entry.get("ros__parameters", {}), Mapping):
        raise ConfigError(f"section '{node}' must be '{node}: ros__parameters: {{...}}'")
    return flatten_params(entry.get("ros__parameters") or {})


@dataclass(frozen=True)
class Scenario:
    """Everything an offline run needs.

    Attributes:
        sim: simulator settings (``sim`` section).
        controller: controller settings (``apc_controller`` section).
        pushes: the timed pushes (``disturbance.schedule``), in file order.
        duration: sim time to run [s] (``bringup.duration``, default 10 s).
        path: the file it came from (None if built from a dict).
    """

    sim: SimConfig
    controller: ControllerConfig
    pushes: tuple[Push, ...] = ()
    duration: float = DEFAULT_DURATION
    path: Path | None = None

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], path: Path | None = None) -> Scenario:
        """From a parsed scenario document.

        Raises:
            ConfigError: a bad section, name or value (the message says where).
        """
        if not isinstance(doc, Mapping):
            raise ConfigError("a scenario must be a mapping of node sections")
        sim_params = {
            k: v for k, v in section(doc, "sim").items() if k not in NODE_ONLY_PARAMETERS["sim"]
        }
        ctrl_params = {
            k: v
            for k, v in section(doc, "apc_controller").items()
            if k not in NODE_ONLY_PARAMETERS["apc_controller"]
        }
        try:
            sim = SimConfig.from_params(sim_params)
        except ConfigError as exc:
            raise ConfigError(f"sim: {exc}") from exc
        except TypeError as exc:
            raise ConfigError(f"sim: {exc}") from exc
        try:
            controller = config_from_params(ctrl_params)
        except ConfigError as exc:
            raise ConfigError(f"apc_controller: {exc}") from exc
        disturbance = section(doc, "disturbance")
        pushes = pushes_from_schedule(
            {k: v for k, v in disturbance.items() if k.startswith("schedule.")}
        )
        bringup = section(doc, "bringup")
        duration = bringup.get("duration", DEFAULT_DURATION)
        try:
            duration = float(duration)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"bringup.duration={duration!r} must be a number") from exc
        if not (math.isfinite(duration) and duration > 0.0):
            raise ConfigError(f"bringup.duration={duration} must be > 0 s")
        if tuple(sim.joint_names) != controller.joints:
            raise ConfigError(
                f"sim joint_names {list(sim.joint_names)} must equal apc_controller joints "
                f"{list(controller.joints)}"
            )
        return cls(sim, controller, pushes, duration, path)

    @classmethod
    def from_file(cls, path: str | Path) -> Scenario:
        """Load a scenario YAML file.

        Raises:
            ConfigError: unreadable file, bad YAML, or a bad section/name/value.
        """
        path = Path(path)
        doc = read_document(path)
        try:
            return cls.from_dict(doc, path)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from exc


def read_document(path: str | Path) -> dict[str, Any]:
    """The parsed scenario file (a ROS 2 parameters file: node name -> ``ros__parameters``).

    Raises:
        ConfigError: unreadable file, bad YAML, or not a mapping at the top level.
    """
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read scenario {path}: {exc}") from exc
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: not a ROS 2 parameters file (top level must be a mapping)")
    return doc


def load_scenario(path: str | Path) -> Scenario:
    """Shorthand for :meth:`Scenario.from_file`."""
    return Scenario.from_file(path)
