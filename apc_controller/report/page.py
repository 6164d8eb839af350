"""``report.html``: one self-contained page per run, and one that compares runs (id vs apc).

Self-contained: the figures are embedded as ``data:`` URIs, the style is inline, there is no
script, and a Content-Security-Policy forbids the page any request (``default-src 'none'``), so
it shows the same from a mail attachment, an archive or a machine without network. The only
links are relative ones from the comparison to each run's own page.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from apc_controller.report.coverage import window_text
from apc_controller.report.metrics import TABLE_ROWS, cell

PAGE = "report.html"
_MAX_HOLES = 12  # listed in the verdict; the coverage table has them all
_CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"
_STYLE = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 0 auto; max-width: 1260px; padding: 12px;
       color: #1d2731; }
h1 { font-size: 22px; margin: 4px 0; } h2 { font-size: 17px; margin: 18px 0 6px;
     border-bottom: 1px solid #d0d7de; }
.source { color: #57606a; margin: 0 0 8px; word-break: break-all; }
.verdict { padding: 8px 12px; border-radius: 6px; font-weight: 600; margin: 6px 0; }
.ok { background: #dafbe1; color: #116329; } .bad { background: #ffebe9; color: #a40e26; }
.cards { display: flex; flex-wrap: wrap; gap: 8px; margin: 8px 0; }
.card { border: 1px solid #d0d7de; border-radius: 6px; padding: 6px 10px; min-width: 130px; }
.card b { display: block; font-size: 18px; } .card span { color: #57606a; font-size: 12px; }
.grid { display: grid; grid-template-columns: 1fr 1fr; gap: 10px; align-items: start; }
figure { margin: 0; border: 1px solid #d0d7de; border-radius: 6px; padding: 4px; }
figure img { width: 100%; height: auto; display: block; }
figcaption { color: #57606a; font-size: 12px; padding: 2px 4px; }
table { border-collapse: collapse; font-size: 13px; }
td, th { border: 1px solid #d0d7de; padding: 2px 8px; text-align: left; vertical-align: top; }
th { background: #f6f8fa; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.hole td { background: #fff1f0; }
pre { background: #f6f8fa; padding: 8px; overflow-x: auto; font-size: 12px; }
.cols { display: grid; grid-template-columns: 1fr 1fr; gap: 16px; }
.side { display: grid; grid-template-columns: auto 1fr; gap: 16px; align-items: start; }
"""
_FIGURE_CAPTIONS = {
    "fig8_joint_tracking.png": "Fig. 8: reference (dotted) and actual joint trajectories",
    "fig9_tracking_error.png": "Fig. 9: joint tracking error",
    "fig10_zmp.png": "Fig. 10: measured and model ZMP with the support polygon",
    "fig11_torques.png": "Fig. 11: commanded torques and their limits",
    "compare_overlay.png": "Overlay: ZMP, foot tilt and torques of every run",
}


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def embed_png(path: Path, alt: str) -> str:
    """An ``<img>`` holding the PNG at ``path`` as a data: URI ("" if there is no such file)."""
    if not path.is_file():
        return ""
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img src="data:image/png;base64,{data}" alt="{_e(alt)}">'


def _figure(path: Path, caption: str | None = None) -> str:
    caption = caption or _FIGURE_CAPTIONS.get(path.name, path.name)
    img = embed_png(path, caption)
    if not img:
        return ""
    return f"<figure>{img}<figcaption>{_e(caption)}</figcaption></figure>"


def _head(title: str) -> str:
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta http-equiv="Content-Security-Policy" content="{_CSP}">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>{_e(title)}</title><style>{_STYLE}</style></head><body>")  # fmt: skip


def _verdict(metrics: Mapping[str, Any]) -> str:
    complete, cov = metrics.get("complete"), metrics.get("coverage") or {}
    if complete:
        first, last = cov["span_steps"]
        return (f'<p class="verdict ok">Recording complete: every per-step topic holds steps '
                f"{first}..{last} ({last - first + 1} steps).</p>")  # fmt: skip
    if complete is None:
        return '<p class="verdict bad">Coverage of the recording not checked.</p>'
    holes = cov.get("holes", ())
    items = "".join(f"<li>{_e(h['text'])}</li>" for h in holes[:_MAX_HOLES])
    if len(holes) > _MAX_HOLES:
        items += f"<li>and {len(holes) - _MAX_HOLES} more (metrics.json lists them all)</li>"
    return (f'<div class="verdict bad">Recording INCOMPLETE ({len(holes)} hole(s)): '
            f"{_e(window_text(cov))}.<ul>{items}</ul></div>")


def _cards(metrics: Mapping[str, Any]) -> str:
    def pct(x: float | None) -> str:
        return "n/a" if x is None else f"{100 * x:.1f} %"

    fell, when = metrics.get("fell"), metrics.get("fall_time_s")
    fell_text = "no" if not fell else "yes" if when is None else f"yes, at {when:.3f} s"
    items = [
        ("fell", fell_text),
        ("max tracking error [rad]", cell("x", metrics.get("max_tracking_error_rad"))),
        ("ZMP inside polygon", pct(metrics.get("zmp_inside_fraction"))),
        ("APC active", pct(metrics.get("apc_active_fraction"))),
        ("max |τ| [N·m]", cell("x", metrics.get("max_abs_torque_nm"))),
        ("saturated steps", pct(metrics.get("saturated_fraction"))),
        ("pushes", cell("pushes", metrics.get("pushes"))),
        ("sim time [s]", cell("x", metrics.get("duration_s"))),
    ]  # fmt: skip
    return '<div class="cards">' + "".join(
        f"<div class=\"card\"><span>{_e(k)}</span><b>{_e(v)}</b></div>" for k, v in items
    ) + "</div>"


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]],
           classes: Sequence[str] | None = None) -> str:  # fmt: skip
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = []
    for i, row in enumerate(rows):
        cls = f' class="{classes[i]}"' if classes and classes[i] else ""
        tds = "".join(
            f'<td class="num">{_e(c)}</td>' if isinstance(c, int | float) and not isinstance(
                c, bool) else f"<td>{_e(c)}</td>" for c in row)  # fmt: skip
        body.append(f"<tr{cls}>{tds}</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def _push_rows(requests: Sequence[Any]) -> list[list[Any]]:
    rows = []
    for i, r in enumerate(requests):
        if isinstance(r, Mapping):
            rows.append([r.get("id", i + 1), r.get("link", ""), json.dumps(r.get("force", "")),
                         json.dumps(r.get("offset", "")), r.get("start", ""),
                         r.get("duration", "")])  # fmt: skip
        else:
            rows.append([i + 1, str(r), "", "", "", ""])
    return rows


_PUSH_HEADER = ["id", "link", "force [N]", "offset [m]", "start [s]", "duration [s]"]


def _scenario(scenario: Path | None, requests: Sequence[Any]) -> str:
    """The scenario file (its pushes, duration and mode, its text) and the push requests that
    the recording holds."""
    parts = ["<h2>Scenario</h2>"]
    if scenario is not None and scenario.is_file():
        parts.append(f"<p>Scenario file <code>{_e(scenario)}</code></p>")
        parts.append(_scenario_summary(scenario))
        parts.append(f"<details><summary>its parameters</summary><pre>"
                     f"{_e(scenario.read_text(errors='replace'))}</pre></details>")  # fmt: skip
    else:
        parts.append("<p>Scenario file not given (<code>apc_report --scenario FILE</code>).</p>")
    if requests:
        parts.append("<p>Push requests recorded on <code>/sim/push</code>:</p>")
        parts.append(_table(_PUSH_HEADER, _push_rows(requests)))
    else:
        parts.append("<p>No push request recorded on <code>/sim/push</code>.</p>")
    return "".join(parts)


def _scenario_summary(path: Path) -> str:
    from apc_controller.scenario import load_scenario  # pinocchio: only for a page with one
    from msg_tools.errors import ApcError

    try:
        sc = load_scenario(path)
    except ApcError as exc:
        return f"<p>Not a valid scenario: {_e(exc)}</p>"
    mode = getattr(sc.controller, "mode", "")
    rows = [[i + 1, p.link, json.dumps(list(p.force)), json.dumps(list(p.offset)), p.start,
             p.duration] for i, p in enumerate(sc.pushes)]  # fmt: skip
    return (f"<p>{_e(sc.duration)} s of sim time, controller mode <code>{_e(mode)}</code> "
            f"(<code>apc_bringup --mode/--compare</code> may override it); pushes scheduled:</p>"
            + _table(_PUSH_HEADER, rows))


def _pushes(metrics: Mapping[str, Any]) -> str:
    pushes = metrics.get("pushes")
    if pushes is None:
        return "<h2>Pushes applied</h2><p>No <code>/sim/applied_wrench</code> in the recording.</p>"
    rows = [[i + 1, p["link"], p["start_s"], p["duration_s"], json.dumps(p["force"])]
            for i, p in enumerate(pushes)]  # fmt: skip
    return ("<h2>Pushes applied</h2><p>As the simulator applied them "
            "(<code>/sim/applied_wrench</code>):</p>"
            + _table(["dist", "link", "start [s]", "duration [s]", "force [N], world"], rows))


def _metrics_table(metrics: Mapping[str, Any]) -> str:
    rows = [[label, cell(key, metrics.get(key))] for key, label in TABLE_ROWS]
    extra = [("effort_limit_source", "effort limits from"), ("fall_source", "fall from"),
             ("tracking_pairs", "steps with a reference")]  # fmt: skip
    rows += [[label, cell(key, metrics[key])] for key, label in extra if key in metrics]
    return "<h2>Metrics</h2>" + _table(["metric", "value"], rows)


def coverage_table(metrics: Mapping[str, Any]) -> str:
    """The per-topic coverage of a run as an HTML table (the holes highlighted)."""
    cov = metrics.get("coverage")
    if not cov:
        return "<p>Coverage not checked.</p>"
    rows, classes = [], []
    for topic, t in cov["topics"].items():
        span = "none" if t["first"] is None else f"{t['first']}..{t['last']}"
        holes = ", ".join(f"{a}..{b}" for a, b in t["holes"]) or "none"
        rows.append([topic, t["messages"], t["steps"], span, t["repeated"], t["missing"], holes])
        classes.append("hole" if t["missing"] else "")
    table = _table(["topic", "messages", "distinct steps", "steps", "repeated", "missing",
                    "holes"], rows, classes)  # fmt: skip
    absent = cov.get("absent") or []
    note = f"<p>Not recorded: {_e(', '.join(absent))}</p>" if absent else ""
    step = f"<p>Step {_e(cov['step_s'])} s; a step is a distinct stamp / step.</p>"
    return table + note + step


def run_page(metrics: Mapping[str, Any], out_dir: Path, *, scenario: Path | None = None,
             push_requests: Sequence[Any] = (), title: str | None = None) -> Path:  # fmt: skip
    """Write ``out_dir/report.html`` for one run from its metrics and the figures beside them.

    Returns:
        The page's path.
    """
    title = title or f"apc run report: {Path(metrics['source']).parent.name or metrics['source']}"
    figures = "".join(_figure(out_dir / name) for name in metrics.get("figures") or ())
    notes = "".join(f"<li>{_e(n)}</li>" for n in metrics.get("notes") or ())
    body = [
        _head(title),
        f"<h1>{_e(title)}</h1><p class=\"source\">{_e(metrics['source'])}</p>",
        _verdict(metrics),
        _cards(metrics),
        f'<h2>Figures</h2><div class="grid">{figures}</div>' if figures else "",
        f'<div class="cols"><div>{_scenario(scenario, push_requests)}{_pushes(metrics)}</div>'
        f"<div>{_metrics_table(metrics)}</div></div>",
        "<h2>Recording coverage</h2>",
        coverage_table(metrics),
        f"<h2>Notes</h2><ul>{notes}</ul>" if notes else "",
        "</body></html>\n",
    ]
    path = out_dir / PAGE
    path.write_text("".join(body), encoding="utf-8")
    return path


def compare_page(runs: Mapping[str, Mapping[str, Any]], run_dirs: Mapping[str, Path],
                 out_dir: Path, *, scenario: Path | None = None,
                 push_requests: Sequence[Any] = ()) -> Path:  # fmt: skip
    """Write ``out_dir/report.html`` comparing runs (e.g. id and apc): verdicts, metrics side by
    side, the overlay, then each figure of the runs side by side.

    Args:
        runs: name -> metrics.
        run_dirs: name -> the folder of that run's report (its figures, its own page).
        out_dir: holds ``compare_overlay.png``; gets the page.
        scenario, push_requests: what the runs were asked to do (shown once).

    Returns:
        The page's path.
    """
    names = list(runs)
    title = f"apc comparison: {' vs '.join(names)}"
    if scenario is not None:
        title += f" ({scenario.name})"
    verdicts = "".join(
        f"<div><h2>{_e(n)}</h2>{_verdict(runs[n])}{_cards(runs[n])}"
        + (f'<p><a href="{_e(_relative(run_dirs[n] / PAGE, out_dir))}">the page of this run</a>'
           "</p>" if (run_dirs[n] / PAGE).is_file() else "")
        + "</div>"
        for n in names
    )  # fmt: skip
    rows = [[label, *(cell(key, runs[n].get(key)) for n in names)] for key, label in TABLE_ROWS]
    side = []
    for fig in ("fig8_joint_tracking.png", "fig9_tracking_error.png", "fig10_zmp.png",
                "fig11_torques.png"):  # fmt: skip
        cells = [_figure(run_dirs[n] / fig, f"{n}: {_FIGURE_CAPTIONS[fig]}") for n in names]
        if any(cells):
            side.append(f'<div class="grid">{"".join(cells)}</div>')
    coverage = "".join(f"<h3>{_e(n)}</h3>{coverage_table(runs[n])}" for n in names)
    body = [
        _head(title),
        f"<h1>{_e(title)}</h1>",
        f'<div class="cols">{verdicts}</div>',
        '<div class="side"><div><h2>Metrics side by side</h2>',
        _table(["metric", *names], rows),
        "</div><div><h2>Overlay</h2>",
        _figure(out_dir / "compare_overlay.png"),
        "</div></div>",
        "<h2>The figures of each run</h2>",
        "".join(side),
        _scenario(scenario, push_requests),
        "<h2>Recording coverage</h2>",
        coverage,
        "</body></html>\n",
    ]
    path = out_dir / PAGE
    path.write_text("".join(body), encoding="utf-8")
    return path


def _relative(target: Path, start: Path) -> str:
    import os

    return Path(os.path.relpath(target.resolve(), start.resolve())).as_posix()
