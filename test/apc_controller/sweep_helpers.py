"""Small factories and checks shared by the apc_sweep tests."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from apc_controller import sweep
from apc_controller.survival import SurvivalConfig
from apc_controller.sweep import SweepSettings
from msg_tools.paths import share_file

POINT_FIELDS = ("force", "fail_force", "trials", "verdict", "fail_verdict", "capped",
                "baseline_failed", "fraction", "tilt_target_met")  # fmt: skip


def tiny(directions: tuple[float, ...] = (0.0, 90.0)) -> SweepSettings:
    """2 controllers x 1 phase x ``directions``, 2 N grid, 0.5 s recovery: a few seconds."""
    return SweepSettings(
        scenario=str(share_file("config/paper_squat.yaml")),
        controllers=("id", "orthogonal"),
        phases={"start": 1.0},
        directions=directions,
        resolution=2.0,
        survival=SurvivalConfig(recovery_time=0.5),
    )


def essence(doc: dict[str, Any]) -> dict[tuple[str, str, str], tuple]:
    """What must not depend on where the sweep ran: every point's result and verdicts."""
    return {
        (c, ph, k): tuple(json.dumps(r[f], sort_keys=True) for f in POINT_FIELDS)
        for c, phases in doc["results"].items()
        for ph, dirs in phases.items()
        for k, r in dirs.items()
    }


def trial_lines(directory: Path) -> list[dict[str, Any]]:
    path = directory / sweep.TRIALS_FILE
    if not path.exists():
        return []
    lines = path.read_text().splitlines()
    return [json.loads(x) for x in lines if '"kind":"trial"' in x]


def trial_verdicts(directory: Path) -> dict[tuple, str]:
    return {
        (r["controller"], r["phase"], r["direction"], r["index"]): json.dumps(r["verdict"])
        for r in trial_lines(directory)
    }


def wait_for(condition: Callable[[], Any], timeout: float, what: str) -> Any:
    """Poll ``condition`` until it returns something true; fail after ``timeout`` [s]."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


