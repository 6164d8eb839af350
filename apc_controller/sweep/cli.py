"""``apc_sweep``: the command line of the push-recovery map.

    apc_sweep [--output runs/sweep] [--workers 2 | --scheduler tcp://HOST:8786]
              [--quick] [--controllers id,orthogonal,...] [--phases start,mid_descent,bottom]
              [--directions 8] [--resolution 0.25] [--scenario FILE] [--push-link trunk]
              [--verify-ros N] [--verify-only] [--report-only] [--optimal | --optimal-saved]
              [--list]
    apc_sweep --resume DIR [--workers N | --scheduler ADDRESS]
    apc_sweep --bench [--output DIR]

Exit codes: 0 done, 1 a trial or the ROS verification failed, 2 bad input (options, scenario,
an unreachable scheduler, a ``--resume`` of something that is not a sweep), 130 interrupted by
Ctrl-C or SIGTERM (the output directory can be resumed).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from apc_controller.status_line import MODES
from apc_controller.survival import SurvivalConfig
from apc_controller.sweep.bounds import refresh_bounds
from apc_controller.sweep.engine import EngineConfig
from apc_controller.sweep.progress import Progress, log
from apc_controller.sweep.run import SweepInterruptedError, run_sweep
from apc_controller.sweep.settings import (
    DEFAULT_PHASES,
    QUICK_CONTROLLERS,
    QUICK_DIRECTIONS,
    SweepSettings,
    default_phases,
    direction_angles,
    load_base,
)
from apc_controller.sweep.store import TrialStore
from apc_controller.sweep.tables import markdown_table, summarize, write_outputs
from apc_controller.sweep.variants import available_variants
from apc_controller.sweep.verify import verify_ros
from msg_tools.errors import ApcError, ConfigError
from msg_tools.paths import share_file

__all__ = ["main", "parse_args", "settings_from_args"]

#: Options that define the map: not with --resume (the trial file has the settings).
MAP_OPTIONS = (
    "scenario", "controllers", "phases", "directions", "resolution", "push_link", "bracket",
    "max_force", "max_tilt_deg", "recovery_time", "max_joint_error",
)  # fmt: skip


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="apc_sweep",
        description="The push-recovery map: the largest push each controller survives, by "
        "direction and squat phase, next to the capture-point bound; trials run on a Dask "
        "cluster (local by default) and are saved as they finish.",
    )
    add = parser.add_argument
    add("--scenario", type=Path, help="base scenario (default: paper_squat.yaml)")
    add("--output", type=Path, default=Path("runs/sweep"), help="output folder (runs/sweep)")
    add("--workers", type=int, default=2,
        help="processes of the local cluster (default 2; 0: one worker thread in this process)")
    add("--scheduler", metavar="ADDRESS",
        help="use a running Dask cluster, e.g. tcp://10.0.0.5:8786 (then --workers is unused)")
    add("--resume", type=Path, metavar="DIR",
        help="continue the sweep in DIR (its settings; the trials done are not run again)")
    add("--dashboard-address", default="127.0.0.1:0",
        help="local cluster's dashboard, HOST:PORT (default 127.0.0.1:0: loopback, a free "
        "port; its pages need bokeh)")
    add("--connect-timeout", type=float, default=10.0,
        help="seconds to wait for the scheduler and a first worker (10)")
    add("--progress", choices=MODES, default="auto",
        help="progress display: bar on a terminal, lines otherwise (auto)")
    add("--progress-interval", type=float, default=10.0, help="seconds between lines (10)")
    add("--controllers", help="comma-separated variants (default: all but mpc; --list)")
    add("--phases", help=f"comma-separated phases (default: {','.join(DEFAULT_PHASES)})")
    add("--directions", type=int, help="number of directions (8)")
    add("--resolution", type=float, help="force resolution [N] (0.25)")
    add("--push-link", help="pushed link (default trunk)")
    add("--bracket", type=float, help="first upper bracket / bound (3)")
    add("--max-force", type=float, help="largest force tried [N] (200)")
    add("--max-tilt-deg", type=float, help="survival: tilt [deg] (5)")
    add("--recovery-time", type=float, help="survival: [s] (2)")
    add("--max-joint-error", type=float, help="survival: [rad] (0.05)")
    add("--quick", action="store_true",
        help="2 directions (0, 90 deg), phase start, id + orthogonal, resolution 1 N")
    add("--verify-ros", type=int, default=0, metavar="N",
        help="re-run N points through apc_bringup")
    add("--verify-only", action="store_true",
        help="no sweep: verify the points of OUTPUT/sweep.json")
    add("--report-only", action="store_true",
        help="no sweep: recompute the bounds and rewrite the table and plots of OUTPUT/sweep.json")
    add("--optimal", action="store_true",
        help="also compute the optimal bound of every point (trajectory optimisation, minutes "
        "per point; saved per point in OUTPUT/optimal and resumed); with --report-only: for "
        "the points of OUTPUT/sweep.json")
    add("--optimal-saved", action="store_true",
        help="show the optimal bounds saved in OUTPUT/optimal by an earlier --optimal run, "
        "compute none (the other points 'n/a')")
    add("--bench", action="store_true",
        help="measure trials/s with 1 and 2 local workers and the engine's overhead per trial")
    add("--list", action="store_true", help="print controllers and phases, exit")
    args = parser.parse_args(argv)  # fmt: skip
    if args.workers < 0:
        parser.error(f"--workers={args.workers} must be >= 0")
    if args.resolution is not None and not args.resolution > 0:
        parser.error(f"--resolution={args.resolution} must be > 0")
    if not args.progress_interval > 0:
        parser.error(f"--progress-interval={args.progress_interval} must be > 0")
    if args.verify_only and args.verify_ros <= 0:
        parser.error("--verify-only needs --verify-ros N")
    if args.report_only and (args.verify_only or args.verify_ros > 0):
        parser.error("--report-only runs nothing: not with --verify-only / --verify-ros")
    if args.optimal and args.optimal_saved:
        parser.error("--optimal computes the missing points, --optimal-saved none: one of them")
    if args.resume is not None:
        given = [f"--{name.replace('_', '-')}" for name in MAP_OPTIONS
                 if getattr(args, name) is not None]  # fmt: skip
        given += ["--quick"] if args.quick else []
        if given:
            parser.error(f"--resume takes the map from DIR: not with {', '.join(given)}")
        if args.verify_only or args.report_only:
            parser.error("--resume runs the rest of a sweep: not with --verify-only/--report-only")
    return args


def _default(value: Any, fallback: Any) -> Any:
    return fallback if value is None else value


def settings_from_args(args: argparse.Namespace) -> SweepSettings:
    """The sweep an argument list asks for (``--quick`` sets the coarse defaults)."""
    scenario = args.scenario or share_file("config/paper_squat.yaml")
    base = load_base(scenario)
    phases_all = default_phases(base.controller, base.sim.time_step)
    variants = available_variants()
    names = [v.name for v in variants]
    if args.quick:
        controllers = [c for c in QUICK_CONTROLLERS if c in names]
        phase_names = ["start"]
        directions: tuple[float, ...] = QUICK_DIRECTIONS
        resolution = 1.0
    else:
        controllers = [v.name for v in variants if v.default]
        phase_names = list(DEFAULT_PHASES)
        directions = direction_angles(_default(args.directions, 8))
        resolution = 0.25
    if args.controllers:
        controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    if args.phases:
        phase_names = [c.strip() for c in args.phases.split(",") if c.strip()]
    unknown = [ph for ph in phase_names if ph not in phases_all]
    if unknown:
        raise ConfigError(f"unknown phase(s) {unknown}; available: {list(phases_all)}")
    survival = SurvivalConfig(
        _default(args.max_tilt_deg, 5.0),
        _default(args.recovery_time, 2.0),
        _default(args.max_joint_error, 0.05),
    )
    return SweepSettings(
        scenario=str(scenario),
        controllers=tuple(controllers),
        phases={ph: phases_all[ph] for ph in phase_names},
        directions=directions,
        push_link=_default(args.push_link, "trunk"),
        resolution=_default(args.resolution, resolution),
        bracket_factor=_default(args.bracket, 3.0),
        max_force=_default(args.max_force, 200.0),
        survival=survival,
    )


def _engine(args: argparse.Namespace) -> EngineConfig:
    return EngineConfig(args.scheduler, args.workers, args.dashboard_address, args.connect_timeout)


def _read_doc(out: Path) -> dict[str, Any]:
    path = out / "sweep.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read {path}: {exc}") from exc


def _list(args: argparse.Namespace) -> int:
    scenario = args.scenario or share_file("config/paper_squat.yaml")
    base = load_base(scenario)
    print("controllers:", ", ".join(v.name for v in available_variants()))
    phases = default_phases(base.controller, base.sim.time_step)
    print("phases:", ", ".join(f"{k}={v:g}s" for k, v in phases.items()))
    return 0


def _bench(args: argparse.Namespace) -> int:
    from apc_controller.sweep.bench import format_bench, measure

    result = measure(quick=args.quick)
    print(format_bench(result))
    args.output.mkdir(parents=True, exist_ok=True)
    (args.output / "bench.json").write_text(json.dumps(result, indent=1) + "\n")
    log(f"wrote {args.output / 'bench.json'}")
    return 0


def _stop_on_sigterm() -> None:
    """SIGTERM (a batch system's time limit, ``kill``) stops the sweep as Ctrl-C does: the
    cluster is closed and the output directory stays resumable. SIGINT too, explicitly: a
    process started in the background by a non-interactive shell inherits SIGINT ignored, and
    Python then installs no KeyboardInterrupt for it, so Ctrl-C (or a launcher's SIGINT)
    would be lost."""
    if threading.current_thread() is not threading.main_thread():
        return

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
    signal.signal(signal.SIGINT, interrupt)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``apc_sweep`` with ``argv`` (default: the command line); returns the exit code."""
    args = parse_args(argv)
    try:
        if args.list:
            return _list(args)
        if args.bench:
            return _bench(args)
        out = args.resume if args.resume is not None else args.output
        if args.verify_only or args.report_only:
            doc = _read_doc(out)
            if args.report_only:
                refresh_bounds(doc)
        else:
            engine = _engine(args)
            if argv is None:  # the command itself, not a call from Python
                _stop_on_sigterm()
            progress = Progress(mode=args.progress, interval=args.progress_interval)
            if args.resume is not None:
                settings = SweepSettings.from_dict(TrialStore.read(out)[0]["settings"])
            else:
                settings = settings_from_args(args)
            doc = run_sweep(settings, engine, out, args.resume is not None, progress)
        if args.optimal or args.optimal_saved:
            from apc_controller.optimal_bound import OptimalBoundConfig
            from apc_controller.sweep.optimal import attach_optimal, run_optimal

            if argv is None and args.optimal:
                _stop_on_sigterm()
            config = OptimalBoundConfig()
            table = run_optimal(SweepSettings.from_dict(doc["settings"]), _engine(args), out,
                                config, compute=args.optimal)  # fmt: skip
            attach_optimal(doc, table, config)
        if args.verify_ros > 0:
            doc["verify_ros"] = verify_ros(doc, args.verify_ros, out)
        doc["summary"] = summarize(doc)
        paths = write_outputs(doc, out)
        log("wrote " + ", ".join(str(p_) for p_ in paths))
        log(f"sweep wall time {doc['wall_time_s']:.1f} s")
        print(markdown_table(doc))
    except SweepInterruptedError as exc:
        print(f"[apc_sweep] {exc}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("[apc_sweep] interrupted", file=sys.stderr)
        return 130
    except ConfigError as exc:
        print(f"[apc_sweep] error: {exc}", file=sys.stderr)
        return 2
    except ApcError as exc:
        print(f"[apc_sweep] error: {exc}", file=sys.stderr)
        return 1
    return 0
