"""The map as a person reads it: the summary (targets, ranking), sweep.md and the polar plots."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from apc_controller.sweep.bounds import points
from apc_controller.sweep.settings import direction_key

__all__ = ["markdown_table", "plot_polar", "summarize", "write_outputs"]


def summarize(doc: Mapping[str, Any]) -> dict[str, Any]:
    """Per controller min/mean fraction, the best variant per point and overall, the targets.

    The overall best variant has the largest smallest fraction over all points (ties: largest
    mean). Targets (issue 8): it survives >= 0.9 × the bound everywhere, is never below ``id``,
    and keeps the foot tilt under the target in every survived push.
    """
    per: dict[str, dict[str, Any]] = {}
    for c, phases in doc["results"].items():
        recs = [r for d in phases.values() for r in d.values()]
        fr = [r["fraction"] for r in recs if r["fraction"] is not None]
        ft = [r["fraction_torque"] for r in recs if r.get("fraction_torque") is not None]
        fo = [r["fraction_optimal"] for r in recs if r.get("fraction_optimal") is not None]
        per[c] = {
            "min_fraction": min(fr) if fr else None,
            "mean_fraction": float(np.mean(fr)) if fr else None,
            "min_fraction_torque": min(ft) if ft else None,
            "mean_fraction_torque": float(np.mean(ft)) if ft else None,
            "min_fraction_optimal": min(fo) if fo else None,
            "mean_fraction_optimal": float(np.mean(fo)) if fo else None,
            "mean_force": float(np.mean([r["force"] for r in recs])) if recs else None,
            "max_tilt_deg_survived": max(r["verdict"]["max_tilt_deg"] for r in recs)
            if recs
            else None,
            "points_tilt_target_met": sum(bool(r["tilt_target_met"]) for r in recs),
            "points": len(recs),
        }
    best_at: dict[str, dict[str, list[str]]] = {}
    for phase, key, recs in points(doc):
        top = max(r["force"] for r in recs.values())
        best_at.setdefault(phase, {})[key] = [c for c, r in recs.items() if r["force"] == top]
    ranked = sorted(
        per,
        key=lambda c: (
            -1.0 if per[c]["min_fraction"] is None else per[c]["min_fraction"],
            -1.0 if per[c]["mean_fraction"] is None else per[c]["mean_fraction"],
        ),
        reverse=True,
    )
    best = ranked[0]
    targets: dict[str, Any] = {"best": best}
    frac_target = 0.9
    recs_best = [recs[best] for _, _, recs in points(doc)]  # phase, then direction order
    targets["fraction_0.9_everywhere"] = all(
        r["fraction"] is not None and r["fraction"] >= frac_target for r in recs_best
    )
    targets["points_below_0.9"] = [
        f"{r['phase']}/{r['direction_deg']:g}"
        for r in recs_best
        if r["fraction"] is None or r["fraction"] < frac_target
    ]
    # Not the target: the same against the bound with the ankle torque limits.
    targets["points_below_0.9_of_torque_bound"] = [
        f"{r['phase']}/{r['direction_deg']:g}"
        for r in recs_best
        if r.get("fraction_torque") is None or r["fraction_torque"] < frac_target
    ]
    if "optimal" in doc:  # issue 17's target: >= 0.9 of the optimal (flat-foot) bound
        # over the points whose optimal bound is known (it may be computed for a part only)
        known = [r for r in recs_best if r.get("fraction_optimal") is not None]
        targets["optimal_points_known"] = len(known)
        targets["points_below_0.9_of_optimal"] = [
            f"{r['phase']}/{r['direction_deg']:g}"
            for r in known
            if r["fraction_optimal"] < frac_target
        ]
    if "id" in doc["results"]:
        worse = [
            f"{phase}/{key}"
            for phase, key, recs in points(doc)
            if recs[best]["force"] < recs["id"]["force"]
        ]
        targets["never_worse_than_id"] = not worse
        targets["points_worse_than_id"] = worse
    targets["tilt_under_target_everywhere"] = all(r["tilt_target_met"] for r in recs_best)
    return {"per_controller": per, "ranking": ranked, "best_per_point": best_at, "targets": targets}


def markdown_table(doc: Mapping[str, Any]) -> str:
    """sweep.md: per phase, force [N] (fraction of the impulse bound) per controller."""
    s = doc["settings"]
    controllers = list(doc["results"])
    summary = doc["summary"]
    lines = [
        "# Push-recovery map (apc_sweep)",
        "",
        f"Largest survived push at `{s['push_link']}` ({s['push_duration']:g} s) per controller,"
        f" phase and direction (0° = +x forward, 90° = +y left), resolution "
        f"{s['resolution']:g} N: `F (F / bound)`; bound = capture-point impulse bound "
        "m ω d(u) / T (finite-duration bound in brackets in the bound column); τ-bound = the "
        "same with d(u) cut by the ankle torque limits (the ankle joint that sets it in "
        "brackets; 'sole' otherwise). "
        f"Survival: tilt ≤ {s['survival']['max_tilt_deg']:g}°, no link but the foot on the "
        f"ground, |q - q_ref| < {s['survival']['max_joint_error']:g} rad "
        f"{s['survival']['recovery_time']:g} s after the push. `*`: foot tilt ≥ "
        f"{s['survival']['target_tilt_deg']:g}° at that force. Wall time "
        f"{doc['wall_time_s']:.0f} s with {doc['workers']} worker(s), {doc['trials']} trials"
        + (f" ({doc['trials_resumed']} of them from an earlier, interrupted run)"
           if doc.get("trials_resumed") else "")  # fmt: skip
        + ".",
        "",
    ]
    best = summary["best_per_point"]
    optimal = doc.get("optimal", {}).get("points")
    if optimal:
        lines += [
            "optimal = the largest push that any torques within the effort limits survive with "
            "the foot kept flat, known in advance (`apc_controller.optimal_bound`: crocoddyl "
            "contact dynamics, mim-solvers CSQP, continuation to "
            f"{doc['optimal']['config']['resolution']:g} N; a lower bound where the solver "
            "failed to find a feasible trajectory that exists); a controller that rocks the foot "
            "(`*`) can exceed it.",
            "",
        ]
    for phase, t in s["phases"].items():
        cp = doc["capture_point"][phase]
        lines += [
            f"## {phase} (push at t = {t:g} s, z_c = {cp['com_height']:.3f} m, "
            f"ω = {cp['omega']:.2f} 1/s)",
            "",
            "| dir [°] | bound [N] | τ-bound [N] | " + ("optimal [N] | " if optimal else "")
            + " | ".join(controllers) + " | best |",
            "|---:|---:|---:|" + ("---:|" if optimal else "") + "---:|" * len(controllers)
            + "---|",
        ]
        for angle in s["directions"]:
            key = direction_key(angle)
            b = cp["directions"][key]
            cells = []
            for c in controllers:
                r = doc["results"][c][phase][key]
                frac = "" if r["fraction"] is None else f" ({r['fraction']:.2f})"
                mark = "" if r["tilt_target_met"] else "*"
                cap = "≥" if r["capped"] else ""
                cells.append(f"{cap}{r['force']:.2f}{frac}{mark}")
            lines.append(
                f"| {angle:g} | {b['force']:.2f} ({b['force_finite']:.2f}) | "
                f"{_torque_cell(b)} | "
                + (f"{_optimal_cell(optimal, phase, key)} | " if optimal else "")
                + " | ".join(cells)
                + f" | {', '.join(best[phase][key])} |"
            )
        lines.append("")
    lines += [
        "## Per controller",
        "",
        "| controller | min fraction | mean fraction | min / mean of τ-bound "
        + ("| min / mean of optimal " if optimal else "")
        + "| mean force [N] | max tilt [°] | tilt < target |",
        "|---|---:|---:|---:|" + ("---:|" if optimal else "") + "---:|---:|---:|",
    ]
    for c in summary["ranking"]:
        r = summary["per_controller"][c]

        def num(x: float | None, fmt: str = ".2f") -> str:
            return "n/a" if x is None else format(x, fmt)

        lines.append(
            f"| {c} | {num(r['min_fraction'])} | {num(r['mean_fraction'])} | "
            f"{num(r.get('min_fraction_torque'))} / {num(r.get('mean_fraction_torque'))} | "
            + (f"{num(r.get('min_fraction_optimal'))} / {num(r.get('mean_fraction_optimal'))} | "
               if optimal else "")
            + f"{num(r['mean_force'])} | {num(r['max_tilt_deg_survived'])} | "
            f"{r['points_tilt_target_met']}/{r['points']} |"
        )
    tg = summary["targets"]
    lines += [
        "",
        f"Best variant (largest smallest fraction): **{tg['best']}**. Targets: "
        f">= 0.9 × bound everywhere: {'yes' if tg['fraction_0.9_everywhere'] else 'no'}"
        + (f" (below at {', '.join(tg['points_below_0.9'])})" if tg["points_below_0.9"] else "")
        + "; never worse than id: "
        + (
            "n/a"
            if "never_worse_than_id" not in tg
            else (
                "yes"
                if tg["never_worse_than_id"]
                else f"no ({', '.join(tg['points_worse_than_id'])})"
            )
        )
        + f"; foot tilt < {s['survival']['target_tilt_deg']:g}° in every survived push: "
        + ("yes" if tg["tilt_under_target_everywhere"] else "no")
        + ".",
        "",
    ]
    below_t = tg.get("points_below_0.9_of_torque_bound")
    if below_t is not None:
        lines += [
            "Against the τ-bound (the same LIP with the ankle torque limits, see "
            "`apc_controller.capture_point`; not the issue's target): the best variant is below "
            f"0.9 at {len(below_t)} of {len(list(points(doc)))} points"
            + (f" ({', '.join(below_t)})" if below_t else "")
            + ".",
            "",
        ]
    below_o = tg.get("points_below_0.9_of_optimal")
    if below_o is not None:
        total = len(list(points(doc)))
        known = tg.get("optimal_points_known", total)
        lines += [
            "Against the optimal bound (issue 17's target: >= 0.9 of it at every point"
            + (f"; computed at {known} of {total} points, 'n/a' elsewhere" if known < total
               else "")
            + f"): the best variant is below 0.9 at {len(below_o)} of {known} points"
            + (f" ({', '.join(below_o)})" if below_o else "")
            + ".",
            "",
        ]
    verify = doc.get("verify_ros")
    if verify:
        lines += ["## Through the ROS stack (apc_bringup)", "", verify.get("summary", ""), ""]
        rows = verify.get("points", [])
        if rows:
            lines += [
                "| controller | phase | dir [°] | force [N] | offline | ROS "
                "| max abs q diff [rad] |",
                "|---|---|---:|---:|---|---|---:|",
            ]
            for r in rows:
                diff = r.get("max_q_difference")
                lines.append(
                    f"| {r['controller']} | {r['phase']} | {r['direction_deg']:g} | "
                    f"{r['force']:.2f} | {r['offline']} | {r.get('ros', 'n/a')} | "
                    f"{'n/a' if diff is None else format(diff, '.2e')} |"
                )
            lines.append("")
    return "\n".join(lines)


def _optimal_cell(optimal: Mapping[str, Any], phase: str, key: str) -> str:
    """The optimal bound [N] of a point ('n/a' if not computed)."""
    rec = optimal.get(phase, {}).get(key)
    return "n/a" if rec is None else f"{rec['force']:.2f}"


def _torque_cell(bound: Mapping[str, Any]) -> str:
    """The τ-bound [N], with the ankle joint that sets it (none: the sole does)."""
    if "force_torque" not in bound:
        return "n/a"
    by = bound.get("limited_by", "sole")
    return f"{bound['force_torque']:.2f}" + ("" if by == "sole" else f" ({by})")


def plot_polar(doc: Mapping[str, Any], phase: str, path: Path) -> None:
    """Polar plot of one phase: every controller's force, the two capture-point bounds and the
    optimal bound when the document has it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = doc["settings"]
    angles = list(s["directions"])
    keys = [direction_key(a) for a in angles]
    theta = np.radians(angles + angles[:1])
    fig = plt.figure(figsize=(8.5, 6.5))
    ax = fig.add_axes((0.07, 0.08, 0.6, 0.8), projection="polar")
    cp = doc["capture_point"][phase]["directions"]
    for name, style in (("force", "k--"), ("force_finite", "k:")):
        vals = [cp[k][name] for k in keys]
        label = "capture-point bound (impulse)" if name == "force" else "bound (finite push)"
        ax.plot(theta, vals + vals[:1], style, linewidth=2, label=label)
    optimal = doc.get("optimal", {}).get("points", {}).get(phase, {})
    if all(k in optimal for k in keys):
        vals = [optimal[k]["force"] for k in keys]
        ax.plot(theta, vals + vals[:1], "k-", linewidth=2.5,
                label="optimal (any torques, foot flat)")
    for c in doc["results"]:
        vals = [doc["results"][c][phase][k]["force"] for k in keys]
        ax.plot(theta, vals + vals[:1], marker="o", markersize=3, linewidth=1.2, label=c)
    ax.set_theta_zero_location("N")  # +x (forward) up
    ax.set_theta_direction(1)  # +y (left) to the left
    ax.set_title(f"Largest survived push [N], phase {phase} (t = {s['phases'][phase]:g} s)")
    ax.set_xlabel("0° = +x (forward), 90° = +y (left); push at the trunk", fontsize=8)
    ax.legend(loc="upper left", bbox_to_anchor=(1.08, 1.0), fontsize=8)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_outputs(doc: Mapping[str, Any], output: Path) -> list[Path]:
    """sweep.json, sweep.md and polar_<phase>.png in ``output``; returns the paths."""
    output.mkdir(parents=True, exist_ok=True)
    paths = [output / "sweep.json", output / "sweep.md"]
    paths[0].write_text(json.dumps(doc, indent=1, default=_json_default) + "\n")
    paths[1].write_text(markdown_table(doc))
    for phase in doc["settings"]["phases"]:
        path = output / f"polar_{phase}.png"
        plot_polar(doc, phase, path)
        paths.append(path)
    return paths


def _json_default(obj: object) -> object:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")
