"""Scenario files for the tests: the paper scenario (config/paper_squat.yaml), shortened, with
one push of the test's choosing instead of the paper's three."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "config" / "paper_squat.yaml"


def short_scenario(
    tmp_path: Path,
    *,
    duration: float = 1.0,
    start: float = 0.5,
    force: Sequence[float] = (2.0, 0.0, 0.0),
    push_duration: float = 0.125,
    name: str = "dist1",
    controller: dict[str, Any] | None = None,
    edit: Callable[[dict[str, Any]], None] | None = None,
    file_name: str = "scenario.yaml",
) -> Path:
    """``tmp_path / file_name``: the paper scenario ``duration`` [s] long with one push ``name``
    of ``force`` [N] on the trunk from ``start`` [s] for ``push_duration`` [s]; ``controller``
    overrides apc_controller parameters, ``edit(doc)`` changes anything else."""
    doc = yaml.safe_load(PAPER.read_text())
    doc["disturbance"]["ros__parameters"]["schedule"] = {
        "names": [name],
        name: {"link": "trunk", "force": [float(f) for f in force], "offset": [0.0, 0.0, 0.0],
               "start": start, "duration": push_duration},
    }
    doc["apc_controller"]["ros__parameters"].update(controller or {})
    doc["bringup"]["ros__parameters"]["duration"] = duration
    if edit is not None:
        edit(doc)
    path = tmp_path / file_name
    path.write_text(yaml.safe_dump(doc))
    return path
