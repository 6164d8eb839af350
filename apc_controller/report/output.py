"""Writing the report of one run: ``metrics.json``, the figures, ``run.npz``, ``report.html``
and the summary printed on stdout."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from apc_controller.report.bag import load_bag
from apc_controller.report.coverage import summary_lines, window_text
from apc_controller.report.metrics import DEFAULT_FALL_TILT_DEG, compute_metrics
from apc_controller.report.page import PAGE, run_page
from apc_controller.report.series import NS, RUN_FILE, ReportError, RunData, run_from_offline
from msg_tools.errors import ApcError


def summary_text(metrics: Mapping[str, Any], out_dir: Path | None = None) -> str:
    """A few lines for stdout: the metrics, then what the recording covers per topic."""

    def num(x: Any, fmt: str) -> str:
        return "n/a" if x is None else format(x, fmt)

    m = metrics
    rtf = f", RTF {m['real_time_factor']:.2f}" if m.get("real_time_factor") else ""
    lines = [f"apc_report: {m['source']} ({m['duration_s']:.3f} s, {m['steps']} steps{rtf})"]
    if m.get("complete") is False:
        lines.append(f"  INCOMPLETE RECORDING: {window_text(m['coverage'])} (see coverage)")
    if m["fell"]:
        when = f" at t = {m['fall_time_s']:.3f} s" if m.get("fall_time_s") is not None else ""
        lines.append(f"  FELL{when} ({m['fall_source']})")
    else:
        lines.append(f"  fell: no (max foot tilt {num(m['max_foot_tilt_deg'], '.2f')} deg)")
    if m["max_tracking_error_rad"] is not None:
        lines.append(
            f"  tracking error: max {m['max_tracking_error_rad']:.4f} rad "
            f"({m['max_tracking_error_joint']}, t = {m['max_tracking_error_time_s']:.3f} s), "
            f"rms {m['rms_tracking_error_rad']:.4f} rad"
        )
    inside = m["zmp_inside_fraction"]
    active = m["apc_active_fraction"]
    n_act = len(m["apc_activations"]) if m["apc_activations"] is not None else None
    lines.append(
        f"  ZMP inside polygon: {num(None if inside is None else 100 * inside, '.1f')} %, "
        f"APC active: {num(None if active is None else 100 * active, '.1f')} % of steps "
        f"({num(n_act, 'd')} activations)"
    )
    sat = m["saturated_fraction"]
    lines.append(
        f"  torque: max |tau| {num(m['max_abs_torque_nm'], '.3f')} N·m, saturated "
        f"{num(None if sat is None else 100 * sat, '.1f')} % of steps"
    )
    if m["pushes"] is not None:
        desc = "; ".join(
            f"{p['start_s']:.3f} s {p['link']} {p['force']} N {p['duration_s']:.3f} s"
            for p in m["pushes"]
        )
        lines.append(f"  pushes: {len(m['pushes'])}" + (f" ({desc})" if desc else ""))
    for note in m["notes"]:
        lines.append(f"  note: {note}")
    if m.get("coverage"):
        lines += summary_lines(m["coverage"])
    if out_dir is not None:
        lines.append(f"  wrote metrics.json and the figures in {out_dir}")
        lines.append(f"  page: {out_dir / PAGE}")
    return "\n".join(lines)


def write_outputs(run: RunData, out_dir: Path, fall_tilt_deg: float = DEFAULT_FALL_TILT_DEG,
                  figures: bool = True, echo: bool = True,
                  scenario: Path | None = None) -> dict[str, Any]:  # fmt: skip
    """Metrics, figures, ``run.npz`` and the page of a run into ``out_dir``; the metrics."""
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = compute_metrics(run, fall_tilt_deg)
    if figures:
        from apc_controller.report import figures as fig  # matplotlib: only when drawing

        metrics["figures"] = fig.write_run_figures(run, metrics, out_dir)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    run.save(out_dir / RUN_FILE)
    run_page(metrics, out_dir, scenario=scenario, push_requests=run.push_requests)
    if echo:
        print(summary_text(metrics, out_dir))
    return metrics


def default_output(bag: Path) -> Path:
    """The folder that holds the bag (``apc_bringup``'s layout: DIR/bag, DIR/metrics.json)."""
    return bag.resolve().parent


def write_report(
    bag: str | Path,
    out_dir: str | Path | None = None,
    *,
    effort_limit: float | None = None,
    fall_tilt_deg: float = DEFAULT_FALL_TILT_DEG,
    figures: bool = True,
    echo: bool = True,
    scenario: str | Path | None = None,
) -> dict[str, Any]:
    """Report on a bag: ``metrics.json``, the four figures, ``run.npz`` and ``report.html`` in
    ``out_dir``.

    Args:
        scenario: the scenario file of the run, shown on the page (optional).

    Returns:
        The metrics; ``metrics["complete"]`` is False when the bag does not hold every step on
        every per-step topic (the metrics are then those of the window they all cover).

    Raises:
        ReportError: bad input (see `load_bag`).
    """
    bag = Path(bag)
    out = Path(out_dir) if out_dir is not None else default_output(bag)
    run = load_bag(bag, effort_limit)
    return write_outputs(run, out, fall_tilt_deg, figures, echo,
                         None if scenario is None else Path(scenario))  # fmt: skip


def _offline_coverage(run: RunData) -> dict[str, Any]:
    """The coverage of an offline run: every series has every step by construction."""
    from apc_controller.report.coverage import check_coverage

    series = {
        "/joint_states": run.t, "/joint_commands": run.t_cmd, "/apc/zmp": run.t_zmp,
        "/apc/zmp_model": run.t_zmp_model, "/apc/active": run.t_active,
        "/apc/reference": run.t, "/sim/foot_pose": run.t_tilt, "/sim/applied_wrench": run.t_push,
    }  # fmt: skip
    stamps = {k: np.rint(np.asarray(v) * NS).astype(np.int64) for k, v in series.items()}
    return check_coverage(stamps, {k: len(v) for k, v in stamps.items()}, run.dt).to_dict()


def write_offline_report(
    scenario: str | Path, mode: str, duration: float, out_dir: str | Path, *, echo: bool = True
) -> dict[str, Any]:
    """Run a scenario offline (no ROS) and report on it like on a bag.

    Raises:
        ReportError: the scenario cannot be loaded or run.
    """
    from apc_controller.loop import run_scenario
    from apc_controller.scenario import load_scenario

    try:
        sc = load_scenario(scenario)
        log = run_scenario(sc, mode, duration)
    except ApcError as exc:
        raise ReportError(f"offline run of {scenario} failed: {exc}") from exc
    config = sc.controller
    limits = np.broadcast_to(np.asarray(config.effort_limits, dtype=float), (len(config.joints),))
    run = run_from_offline(
        log,
        config.polygon().vertices,
        limits,
        config.joints,
        f"offline {scenario} mode={mode}",
        sc.pushes,
    )
    run.coverage = _offline_coverage(run)
    return write_outputs(run, Path(out_dir), DEFAULT_FALL_TILT_DEG, True, echo, Path(scenario))
