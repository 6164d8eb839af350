"""The report of a run: bag -> series -> coverage and metrics -> figures -> one HTML page.

Modules, each importing only those above it:

- `series`: `RunData`, the series of one run on sim time (from a bag or an offline run).
- `coverage`: what a recording holds per per-step topic, its holes, the window all cover.
- `bag`: a bag -> `RunData` (decoded with `msg_tools.conversions`), cut to that window.
- `metrics`: every metric of a run, JSON-ready.
- `figures`: the paper's Fig. 8-11 rebuilt, the overlay of runs (matplotlib).
- `page`: ``report.html``, self-contained, for a run and for a comparison.
- `output`: ``metrics.json``, figures, ``run.npz``, page and printed summary of one run.
- `compare`: runs side by side (``apc_bringup --compare``).
- `cli`: ``apc_report`` (exit codes there).

Importing this package does not import matplotlib (slow) nor rclpy.
"""

from apc_controller.report.bag import TOPICS, load_bag
from apc_controller.report.cli import EXIT_INCOMPLETE, main
from apc_controller.report.compare import compare_runs, load_run
from apc_controller.report.coverage import STEP_TOPICS, Coverage, check_coverage
from apc_controller.report.metrics import (
    DEFAULT_FALL_TILT_DEG,
    compute_metrics,
    inside_polygon,
    push_windows,
    runs_of,
)
from apc_controller.report.output import (
    default_output,
    summary_text,
    write_offline_report,
    write_report,
)
from apc_controller.report.page import PAGE
from apc_controller.report.series import (
    DEFAULT_EFFORT_LIMIT,
    NS,
    RUN_FILE,
    ReportError,
    RunData,
    run_from_offline,
)

#: The figures of one run, in order (`figures.FIGURES`, without importing matplotlib).
FIGURES = (
    "fig8_joint_tracking.png",
    "fig9_tracking_error.png",
    "fig10_zmp.png",
    "fig11_torques.png",
)

__all__ = [
    "DEFAULT_EFFORT_LIMIT", "DEFAULT_FALL_TILT_DEG", "EXIT_INCOMPLETE", "FIGURES", "NS",
    "PAGE", "RUN_FILE", "STEP_TOPICS", "TOPICS", "Coverage", "ReportError",
    "RunData", "check_coverage", "compare_runs", "compute_metrics", "default_output",
    "inside_polygon", "load_bag", "load_run", "main", "push_windows", "run_from_offline",
    "runs_of", "summary_text", "write_offline_report", "write_report",
]  # fmt: skip
