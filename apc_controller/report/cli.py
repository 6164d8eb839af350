"""apc_report: one run (a bag) -> ``metrics.json``, the paper's Fig. 8-11, ``report.html``.

    apc_report BAG [-o DIR] [--scenario FILE] [--effort-limit N·m] [--fall-tilt-deg DEG]
               [--no-figures]

``BAG`` is a rosbag2 directory (ours, ``ros2 bag record -s mcap``'s, rosbags' writer's, also one
left by a killed recorder) or an MCAP file; ``DIR`` defaults to the folder that holds the bag
(the layout of ``apc_bringup``: ``DIR/bag``, ``DIR/metrics.json``, ``DIR/fig*.png``,
``DIR/report.html``). No rclpy.

Exit codes: 0 the report is written and the recording complete; 3 the report is written but the
recording is not complete (``"complete": false`` in metrics.json, the holes listed under
``coverage``, the metrics those of the window every per-step topic covers); 2 bad input (not a
bag, no /joint_states, a bad option: one line on stderr); 1 the report cannot be written.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from apc_controller.report.metrics import DEFAULT_FALL_TILT_DEG
from apc_controller.report.output import write_report
from apc_controller.report.series import ReportError

EXIT_OK = 0
EXIT_CANNOT_WRITE = 1
EXIT_BAD_INPUT = 2
EXIT_INCOMPLETE = 3


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="apc_report",
        description="Metrics, the paper's figures (Fig. 8-11) and one HTML page from a recorded "
        "run; checks first that the recording holds every step on every per-step topic.",
        epilog="exit codes: 0 complete recording, 3 incomplete recording (report written, "
        "metrics.json says \"complete\": false and lists the holes), 2 bad input, "
        "1 cannot write the report",
    )
    parser.add_argument("bag", type=Path, help="rosbag2 directory or MCAP file")
    parser.add_argument("-o", "--output", type=Path, help="output folder (default: the bag's)")
    parser.add_argument("--scenario", type=Path, help="the run's scenario file, for the page")
    parser.add_argument("--effort-limit", type=float, help="[N·m] (default: URDF, else 2)")
    parser.add_argument(
        "--fall-tilt-deg", type=float, default=DEFAULT_FALL_TILT_DEG, help="[deg], default 15"
    )
    parser.add_argument("--no-figures", action="store_true", help="metrics only")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``apc_report``; returns the exit code (see the module docstring)."""
    args = _parser().parse_args(argv)
    if args.effort_limit is not None and not args.effort_limit > 0:
        print(f"apc_report: --effort-limit={args.effort_limit} must be > 0", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not 0 < args.fall_tilt_deg < 90:
        print(
            f"apc_report: --fall-tilt-deg={args.fall_tilt_deg} must be in (0, 90)", file=sys.stderr
        )
        return EXIT_BAD_INPUT
    if args.scenario is not None and not args.scenario.is_file():
        print(f"apc_report: --scenario={args.scenario} is not a file", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        metrics = write_report(
            args.bag,
            args.output,
            effort_limit=args.effort_limit,
            fall_tilt_deg=args.fall_tilt_deg,
            figures=not args.no_figures,
            scenario=args.scenario,
        )
    except ReportError as exc:
        print(f"apc_report: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"apc_report: cannot write the report: {exc}", file=sys.stderr)
        return EXIT_CANNOT_WRITE
    if metrics["complete"] is False:
        holes = metrics["coverage"]["holes"]
        print(f"apc_report: the recording is incomplete ({len(holes)} hole(s), first: "
              f"{holes[0]['text']}): metrics.json says \"complete\": false", file=sys.stderr)
        return EXIT_INCOMPLETE
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
