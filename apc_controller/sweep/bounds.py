"""The analytic reference of the map: the capture-point bounds of every phase and direction
(:mod:`apc_controller.capture_point`), and each result as a fraction of them."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from apc_controller.capture_point import phase_bounds, reference_com_velocity
from apc_controller.controller_config import ControllerConfig
from apc_controller.sweep.settings import SweepSettings, direction_key, load_base

__all__ = ["attach_bounds", "capture_point_table", "points", "refresh_bounds"]


def capture_point_table(
    base: ControllerConfig, settings: SweepSettings
) -> dict[str, dict[str, Any]]:
    """Per phase: the time, pose numbers and the bound of each direction (JSON-ready)."""
    model = base.make_model()
    out: dict[str, dict[str, Any]] = {}
    for phase, t in settings.phases.items():
        bounds = phase_bounds(
            base, t, [math.radians(a) for a in settings.directions], settings.push_duration, model
        )
        v = reference_com_velocity(base, t, model)
        first = bounds[0]
        out[phase] = {
            "time": t,
            "mass": first.mass,
            "com": list(first.com),
            "com_height": first.com_height,
            "omega": first.omega,
            "reference_com_velocity": [float(v[0]), float(v[1])],
            "capture_point_shift_neglected": float(np.hypot(*v) / first.omega),
            "directions": {
                direction_key(a): b.to_dict()
                for a, b in zip(settings.directions, bounds, strict=True)
            },
        }
    return out


def attach_bounds(rec: dict[str, Any], bound: Mapping[str, Any]) -> None:
    """The bounds of a point's direction and the point's force as fractions of them."""

    def fraction(of: float) -> float | None:
        return rec["force"] / of if of > 0 else None

    rec["bound"] = bound["force"]
    rec["bound_finite"] = bound["force_finite"]
    rec["bound_torque"] = bound["force_torque"]
    rec["fraction"] = fraction(bound["force"])
    rec["fraction_finite"] = fraction(bound["force_finite"])
    rec["fraction_torque"] = fraction(bound["force_torque"])


def refresh_bounds(doc: dict[str, Any]) -> None:
    """Recompute the capture-point table of a sweep.json document with this code, and every
    point's fractions (the trials are not re-run: the bounds are analytic)."""
    s = doc["settings"]
    settings = SweepSettings(
        scenario=s["scenario"],
        controllers=tuple(doc["results"]),
        phases=dict(s["phases"]),
        directions=tuple(s["directions"]),
        push_duration=s["push_duration"],
    )
    bounds = capture_point_table(load_base(settings.scenario).controller, settings)
    doc["capture_point"] = bounds
    for phase, key, recs in points(doc):
        for rec in recs.values():
            attach_bounds(rec, bounds[phase]["directions"][key])


def points(doc: Mapping[str, Any]) -> Iterable[tuple[str, str, dict[str, Any]]]:
    """(phase, direction key, controller -> result) of a sweep.json document, phase by phase."""
    for phase in doc["settings"]["phases"]:
        for angle in doc["settings"]["directions"]:
            yield phase, direction_key(angle), {
                c: doc["results"][c][phase][direction_key(angle)] for c in doc["results"]
            }
