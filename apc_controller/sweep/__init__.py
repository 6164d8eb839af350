"""apc_sweep: the push-recovery map: the largest push each controller survives, by direction and
squat phase, next to the capture-point bound.

For each controller variant (:mod:`~apc_controller.sweep.variants`), each phase of the squat and
each horizontal direction, the largest push force at the trunk (0.125 s) the robot survives
(:mod:`apc_controller.survival`) is found by bisection on a grid of ``resolution`` newtons
(:mod:`~apc_controller.sweep.search`): the reported force ``F`` survived and
``F + resolution`` failed, both simulated. The bracket starts at ``[0, 3 × capture-point
bound]`` and doubles while the upper end survives. Each result is also given as a fraction of
the capture-point bound (:mod:`~apc_controller.sweep.bounds`).

Phases (from the reference trajectory, rounded to the step): ``start`` = 1.0 s (the crouch has
started, 12 % of the descent for the paper's squat), ``mid_descent`` = when θ(t) is half-way
down (1.59 s), ``bottom`` = half the period (2.5 s, at rest at the lowest pose).

Modules, in the order a trial passes through them:

* :mod:`~apc_controller.sweep.settings`, :mod:`~apc_controller.sweep.variants`: what is swept;
* :mod:`~apc_controller.sweep.trial` (+ :mod:`~apc_controller.sweep.snapshot`): one push from
  the saved pre-push state, through :func:`apc_controller.loop.closed_loop`;
* :mod:`~apc_controller.sweep.search`: the bisection, one trial at a time;
* :mod:`~apc_controller.sweep.engine`: the Dask cluster the trials run on;
* :mod:`~apc_controller.sweep.run`: the driver (searches -> trials -> results);
* :mod:`~apc_controller.sweep.store`: the trial file (appended per trial, resume);
* :mod:`~apc_controller.sweep.progress`: bar / lines;
* :mod:`~apc_controller.sweep.bounds`, :mod:`~apc_controller.sweep.tables`: bounds, summary,
  sweep.md, plots;
* :mod:`~apc_controller.sweep.verify`: the same pushes through the ROS stack;
* :mod:`~apc_controller.sweep.cli` (``apc_sweep``), :mod:`~apc_controller.sweep.bench`.

Outputs in ``--output``: ``trials.jsonl`` (every trial, appended as it finishes),
``sweep.json`` (settings, bounds, per controller/phase/direction the force, the fractions and
the verdict numbers), ``polar_<phase>.png``, ``sweep.md`` (tables with the best variant per
direction and phase, the targets).
"""

from apc_controller.sweep.bounds import attach_bounds, capture_point_table, refresh_bounds
from apc_controller.sweep.cli import main, parse_args, settings_from_args
from apc_controller.sweep.engine import Engine, EngineConfig, EngineError, run_trial
from apc_controller.sweep.progress import Progress, SweepStatus
from apc_controller.sweep.run import SCHEMA, SweepInterruptedError, run_sweep
from apc_controller.sweep.search import PointResult, bisection, find_max_force
from apc_controller.sweep.settings import (
    DEFAULT_PHASES,
    SweepSettings,
    default_phases,
    direction_angles,
    direction_key,
    load_base,
    sweep_sim_config,
)
from apc_controller.sweep.store import TRIALS_FILE, NotASweepError, TrialStore, provenance
from apc_controller.sweep.tables import markdown_table, plot_polar, summarize, write_outputs
from apc_controller.sweep.trial import PushTrialRunner, TrialSetup, force_vector
from apc_controller.sweep.variants import (
    ControllerVariant,
    available_variants,
    estimate_field,
    method_choices,
    variant_table,
)
from apc_controller.sweep.verify import log_from_bag, verify_ros, verify_scenario

__all__ = [
    "DEFAULT_PHASES",
    "SCHEMA",
    "TRIALS_FILE",
    "ControllerVariant",
    "Engine",
    "EngineConfig",
    "EngineError",
    "NotASweepError",
    "PointResult",
    "Progress",
    "PushTrialRunner",
    "SweepInterruptedError",
    "SweepSettings",
    "SweepStatus",
    "TrialSetup",
    "TrialStore",
    "attach_bounds",
    "available_variants",
    "bisection",
    "capture_point_table",
    "default_phases",
    "direction_angles",
    "direction_key",
    "estimate_field",
    "find_max_force",
    "force_vector",
    "load_base",
    "log_from_bag",
    "main",
    "markdown_table",
    "method_choices",
    "parse_args",
    "plot_polar",
    "provenance",
    "refresh_bounds",
    "run_sweep",
    "run_trial",
    "settings_from_args",
    "summarize",
    "sweep_sim_config",
    "variant_table",
    "verify_ros",
    "verify_scenario",
    "write_outputs",
]
