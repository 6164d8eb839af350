"""The paper's Fig. 8-11 rebuilt from a run, and the id-vs-apc overlay (matplotlib, no pyplot).

The paper's figures are missing from our copy; the text says what they show:

- Fig. 8: reference (dotted) and actual (solid) trajectories of the joints, 10 s of squatting.
- Fig. 9: the tracking error; its maximum is at 2.5 s, the first push.
- Fig. 10: (a) x_ZMP and (b) y_ZMP with the sole region x in [-0.05, 0.1] m, y in [-0.05, 0.05]
  m; the pushes are marked "dist 1..3" at 2.5, 5.5 and 8.5 s; a few samples leave the region for
  an instant.
- Fig. 11: the computed torques tau_1..tau_5 within the +-2 N·m limits.

We add what a reader of a recording needs: the model ZMP next to the measured one, the support
polygon of the controller, the push windows shaded in every figure and the intervals where the
projection (APC) was active.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.figure import Figure

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from apc_controller.report.series import RunData

PUSH_COLOR = "#f4a261"
APC_COLOR = "#2a9d8f"
LIMIT_COLOR = "#c1121f"
RUN_COLORS = ("#1d3557", "#2a9d8f", "#6a4c93", "#8d99ae")
DPI = 110
FIGURES = (
    "fig8_joint_tracking.png",
    "fig9_tracking_error.png",
    "fig10_zmp.png",
    "fig11_torques.png",
)
OVERLAY = "compare_overlay.png"


def _shade_pushes(ax: Axes, pushes: Sequence[Mapping[str, Any]] | None, label: bool) -> None:
    """Shade the push windows; with ``label``, write "dist i" on top (the paper's names)."""
    for i, p in enumerate(pushes or ()):
        start, end = p["start_s"], p["start_s"] + p["duration_s"]
        ax.axvspan(start, end, color=PUSH_COLOR, alpha=0.35, lw=0,
                   label="push window" if i == 0 else None)  # fmt: skip
        if label:
            ax.annotate(f"dist {i + 1}", xy=(start, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(2, -12), textcoords="offset points", fontsize=8, color="#9c4a00",
                        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                              "alpha": 0.8})  # fmt: skip


def _mark_active(ax: Axes, activations: Sequence[Sequence[float]] | None) -> None:
    """A band along the bottom of the axes where the projection was active."""
    for i, (start, end) in enumerate(activations or ()):
        ax.axvspan(start, end, ymin=0.0, ymax=0.06, color=APC_COLOR, alpha=0.9, lw=0,
                   label="APC active" if i == 0 else None)  # fmt: skip


def _figure(width: float, height: float) -> Figure:
    # Fixed margins: constrained layout would double the drawing time.
    fig = Figure(figsize=(width, height))
    bottom = 0.9 / height  # room for the legend under the plots
    fig.subplots_adjust(left=0.1, right=0.98, top=1 - 0.55 / height, bottom=bottom, hspace=0.18)
    return fig


def _finish(fig: Figure, path: Path, ncol: int = 4) -> str:
    """One legend for the whole figure, under the plots, then save."""
    seen: dict[str, Any] = {}
    for ax in fig.axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(label, handle)
    if seen:
        fig.legend(list(seen.values()), list(seen), loc="lower center", ncol=ncol, fontsize=8,
                   frameon=False, bbox_to_anchor=(0.5, 0.0))  # fmt: skip
    fig.savefig(path, dpi=DPI)
    return path.name


def _joint_axes(fig: Figure, n: int) -> list[Axes]:
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    return list(axes)


def plot_joint_tracking(run: RunData, metrics: Mapping[str, Any], path: Path) -> str:
    """Fig. 8: per joint, reference dotted and actual solid [rad] over sim time [s]."""
    n = len(run.joints)
    fig = _figure(10, 1.8 * n + 1.6)
    axes = _joint_axes(fig, n)
    for j, (ax, name) in enumerate(zip(axes, run.joints, strict=True)):
        _shade_pushes(ax, metrics.get("pushes"), label=j == 0)
        if run.q_ref is not None:
            ax.plot(run.t, run.q_ref[:, j], ":", color="k", lw=1.6, label="reference q_r")
        ax.plot(run.t, run.q[:, j], "-", color=RUN_COLORS[0], lw=1.0, label="actual q")
        ax.set_ylabel(f"{name}\n[rad]")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("sim time [s]")
    fig.suptitle("Fig. 8 (rebuilt): reference (dotted) and actual (solid) joint trajectories")
    return _finish(fig, path)


def plot_tracking_error(run: RunData, metrics: Mapping[str, Any], path: Path) -> str:
    """Fig. 9: q - q_r per joint [rad], the maximum marked."""
    fig = _figure(10, 5.0)
    ax = fig.subplots()
    _shade_pushes(ax, metrics.get("pushes"), label=True)
    if run.q_ref is not None:
        err = run.q - run.q_ref
        for j, name in enumerate(run.joints):
            ax.plot(run.t, err[:, j], lw=1.0, label=name)
    t_max, e_max = metrics.get("max_tracking_error_time_s"), metrics.get("max_tracking_error_rad")
    if t_max is not None:
        joint = metrics["max_tracking_error_joint"]
        j = run.joints.index(joint)
        k = int(np.argmin(np.abs(run.t - t_max)))
        value = float(run.q[k, j] - run.q_ref[k, j])
        ax.plot([t_max], [value], "o", ms=8, mfc="none", mec=LIMIT_COLOR,
                label=f"max |e| = {e_max:.4g} rad ({joint}, {t_max:.3f} s)")  # fmt: skip
    else:
        ax.text(0.5, 0.5, "no /apc/reference: no tracking error", transform=ax.transAxes,
                ha="center")  # fmt: skip
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel("sim time [s]")
    ax.set_ylabel("tracking error q - q_r [rad]")
    ax.grid(alpha=0.3)
    ax.set_title("Fig. 9 (rebuilt): joint tracking error")
    return _finish(fig, path)


def _robust_limits(
    values: Sequence[np.ndarray], bounds: tuple[float, float]
) -> tuple[float, float]:
    """y limits holding the bounds and 99.5 % of the samples (instant spikes may go off-scale)."""
    lo, hi = bounds
    finite = [v[np.isfinite(v)] for v in values if v is not None and np.isfinite(v).any()]
    if finite:
        data = np.concatenate(finite)
        lo = min(lo, float(np.percentile(data, 0.25)))
        hi = max(hi, float(np.percentile(data, 99.75)))
    pad = 0.1 * (hi - lo if hi > lo else 1.0)
    return lo - pad, hi + pad


def plot_zmp(run: RunData, metrics: Mapping[str, Any], path: Path) -> str:
    """Fig. 10: (a) x_ZMP, (b) y_ZMP [m], measured and model, polygon edges, pushes, APC."""
    fig = _figure(10, 7.5)
    axes = fig.subplots(2, 1, sharex=True)
    for i, (ax, axis) in enumerate(zip(axes, ("x", "y"), strict=True)):
        _shade_pushes(ax, metrics.get("pushes"), label=True)
        _mark_active(ax, metrics.get("apc_activations"))
        series = []
        if run.zmp is not None:
            ax.plot(run.t_zmp, run.zmp[:, i], "-", color=RUN_COLORS[0], lw=1.0,
                    label="measured ZMP (/apc/zmp)")  # fmt: skip
            series.append(run.zmp[:, i])
        if run.zmp_model is not None:
            ax.plot(run.t_zmp_model, run.zmp_model[:, i], "--", color=RUN_COLORS[1], lw=0.9,
                    alpha=0.8, label="model ZMP (/apc/zmp_model)")  # fmt: skip
            series.append(run.zmp_model[:, i])
        bounds = (0.0, 0.0)
        if run.polygon is not None:
            lo, hi = float(run.polygon[:, i].min()), float(run.polygon[:, i].max())
            bounds = (lo, hi)
            for value, name in ((lo, "min"), (hi, "max")):
                ax.axhline(value, color=LIMIT_COLOR, ls="-.", lw=1.1,
                           label="support polygon edges" if name == "min" else None)  # fmt: skip
        ax.set_ylim(*_robust_limits(series, bounds))
        ax.set_ylabel(f"{axis}_ZMP [m] (sole frame)")
        ax.grid(alpha=0.3)
        ax.set_title(f"({'ab'[i]}) {axis}_ZMP", loc="left", fontsize=10)
        axes[-1].set_xlabel("sim time [s]")
    inside = metrics.get("zmp_inside_fraction")
    share = "" if inside is None else f"; measured ZMP inside the polygon {100 * inside:.1f} %"
    fig.suptitle(f"Fig. 10 (rebuilt): ZMP trajectories{share}")
    return _finish(fig, path)


def plot_torques(run: RunData, metrics: Mapping[str, Any], path: Path) -> str:
    """Fig. 11: the commanded torques tau_1..tau_n [N·m] with their +-limits."""
    n = len(run.joints)
    fig = _figure(10, 1.8 * n + 1.6)
    axes = _joint_axes(fig, n)
    limits = run.effort_limits if run.effort_limits is not None else np.full(n, 2.0)
    for j, (ax, name) in enumerate(zip(axes, run.joints, strict=True)):
        _shade_pushes(ax, metrics.get("pushes"), label=j == 0)
        if run.tau is not None:
            ax.plot(run.t_cmd, run.tau[:, j], "-", color=RUN_COLORS[0], lw=1.0,
                    label="commanded torque (/joint_commands)")  # fmt: skip
        for sign in (1, -1):
            ax.axhline(sign * limits[j], color=LIMIT_COLOR, ls="--", lw=1.0,
                       label=f"±limit {limits[j]:g} N·m" if sign == 1 else None)  # fmt: skip
        ax.set_ylim(-1.15 * limits[j], 1.15 * limits[j])
        ax.set_ylabel(f"τ{j + 1} {name}\n[N·m]")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("sim time [s]")
    sat = metrics.get("saturated_fraction")
    share = "" if sat is None else f"; saturated on {100 * sat:.1f} % of the steps"
    fig.suptitle(f"Fig. 11 (rebuilt): joint torques τ1–τ{n} with their limits{share}")
    return _finish(fig, path)


def write_run_figures(run: RunData, metrics: Mapping[str, Any], out_dir: Path) -> list[str]:
    """The four figures of a run into ``out_dir``; returns their file names."""
    plots = (plot_joint_tracking, plot_tracking_error, plot_zmp, plot_torques)
    return [plot(run, metrics, out_dir / name) for plot, name in zip(plots, FIGURES, strict=True)]


def plot_comparison(
    runs: Mapping[str, RunData], metrics: Mapping[str, Mapping[str, Any]], path: Path
) -> str:
    """Overlay of runs (e.g. id vs apc): x/y ZMP, foot tilt and every torque, one row each."""
    names = list(runs)
    first = runs[names[0]]
    n = len(first.joints)
    fig = _figure(11, 1.9 * (3 + n) + 1.6)
    axes = list(fig.subplots(3 + n, 1, sharex=True, squeeze=False)[:, 0])
    # the same scenario: take the pushes of the run that lasted longest
    longest = max(names, key=lambda k: metrics[k]["duration_s"])
    pushes = metrics[longest].get("pushes")
    for ax in axes:
        _shade_pushes(ax, pushes, label=ax is axes[0])
    for r, name in enumerate(names):
        run, color = runs[name], RUN_COLORS[r % len(RUN_COLORS)]
        m = metrics[name]
        fell = f", fell at {m['fall_time_s']:.2f} s" if m.get("fall_time_s") is not None else ""
        label = f"{name}{fell}"
        if m.get("fall_time_s") is not None:
            for ax in axes:
                ax.axvline(m["fall_time_s"], color=color, ls=":", lw=1.2)
        for i in range(2):
            if run.zmp is not None:
                axes[i].plot(run.t_zmp, run.zmp[:, i], color=color, lw=0.9, alpha=0.85,
                             label=label)  # fmt: skip
        if run.tilt is not None:
            axes[2].plot(run.t_tilt, np.degrees(run.tilt), color=color, lw=1.0, label=label)
        if run.tau is not None:
            for j in range(min(n, run.tau.shape[1])):
                axes[3 + j].plot(run.t_cmd, run.tau[:, j], color=color, lw=0.8, alpha=0.85,
                                 label=label)  # fmt: skip
    for i, axis in enumerate(("x", "y")):
        polygon = next((runs[k].polygon for k in names if runs[k].polygon is not None), None)
        series = [runs[k].zmp[:, i] for k in names if runs[k].zmp is not None]
        bounds = (0.0, 0.0)
        if polygon is not None:
            bounds = (float(polygon[:, i].min()), float(polygon[:, i].max()))
            for b in bounds:
                axes[i].axhline(b, color=LIMIT_COLOR, ls="-.", lw=1.0)
        axes[i].set_ylim(*_robust_limits(series, bounds))
        axes[i].set_ylabel(f"{axis}_ZMP [m]")
    axes[2].set_ylabel("foot tilt [deg]")
    limits = first.effort_limits if first.effort_limits is not None else np.full(n, 2.0)
    for j in range(n):
        ax = axes[3 + j]
        for sign in (1, -1):
            ax.axhline(sign * limits[j], color=LIMIT_COLOR, ls="--", lw=0.9)
        ax.set_ylim(-1.15 * limits[j], 1.15 * limits[j])
        ax.set_ylabel(f"τ{j + 1} {first.joints[j]}\n[N·m]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("sim time [s]")
    tilt = ", ".join(
        f"{k}: max tilt {metrics[k]['max_foot_tilt_deg']:.1f}°"
        for k in names
        if metrics[k].get("max_foot_tilt_deg") is not None and math.isfinite(
            metrics[k]["max_foot_tilt_deg"])
    )  # fmt: skip
    fig.suptitle(f"{' vs '.join(names)}: ZMP, foot tilt and torques ({tilt})")
    return _finish(fig, path)
