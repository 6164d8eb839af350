"""Runs side by side (e.g. the paper's id and apc modes): overlay, tables and one page."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from apc_controller.report.bag import load_bag
from apc_controller.report.metrics import TABLE_ROWS, cell, compute_metrics
from apc_controller.report.page import PAGE, compare_page
from apc_controller.report.series import RUN_FILE, RunData


def load_run(path: str | Path) -> RunData:
    """A run for `compare_runs`: a report folder (``run.npz``), a folder holding ``bag/``, or a
    bag itself.

    Raises:
        ReportError: none of these.
    """
    path = Path(path)
    if path.is_dir() and (path / RUN_FILE).is_file():
        return RunData.load(path / RUN_FILE)
    if path.is_file() and path.suffix == ".npz":
        return RunData.load(path)
    if path.is_dir() and (path / "bag").is_dir():
        return load_bag(path / "bag")
    return load_bag(path)


def _run_dir(path: Path) -> Path:
    """The folder of a run's report (its figures and page) for a `load_run` argument."""
    if path.is_file():
        return path.parent
    if path.is_dir() and ((path / RUN_FILE).is_file() or (path / "bag").is_dir()):
        return path
    return path.parent


def compare_runs(runs: Mapping[str, str | Path], out_dir: str | Path, *,
                 scenario: str | Path | None = None) -> dict[str, Any]:  # fmt: skip
    """Overlay figure (ZMP x/y, foot tilt, torques), a side-by-side metrics table and a page.

    Args:
        runs: id -> report folder, run folder with ``bag/``, or bag; e.g. ``{"id": ..., "apc":
            ...}``.
        out_dir: gets ``compare_overlay.png``, ``compare_metrics.md``, ``compare_metrics.json``
            and ``report.html`` (the runs side by side, their figures embedded).
        scenario: the scenario file of the runs, shown on the page (optional).

    Returns:
        ``{"runs": {id: metrics}, "table": ..., "files": [...], "page": path of the page,
        "complete": every run's recording complete}``.

    Raises:
        ReportError: a run cannot be read.
    """
    from apc_controller.report import figures as fig

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    loaded = {name: load_run(path) for name, path in runs.items()}
    metrics = {name: compute_metrics(run) for name, run in loaded.items()}
    fig.plot_comparison(loaded, metrics, out / fig.OVERLAY)
    names = list(loaded)
    lines = ["| metric | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for key, label in TABLE_ROWS:
        lines.append(
            f"| {label} | " + " | ".join(cell(key, metrics[n][key]) for n in names) + " |"
        )
    (out / "compare_metrics.md").write_text("\n".join(lines) + "\n")
    page = compare_page(
        metrics,
        {n: _run_dir(Path(p)) for n, p in runs.items()},
        out,
        scenario=None if scenario is None else Path(scenario),
        push_requests=next((loaded[n].push_requests for n in names if loaded[n].push_requests),
                           []),
    )  # fmt: skip
    result = {
        "runs": metrics,
        "table": {key: {n: metrics[n][key] for n in names} for key, _ in TABLE_ROWS},
        "files": [fig.OVERLAY, "compare_metrics.md", "compare_metrics.json", PAGE],
        "page": str(page),
        "complete": all(m["complete"] is not False for m in metrics.values()),
    }
    (out / "compare_metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    return result
