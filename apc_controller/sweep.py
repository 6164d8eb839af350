"""apc_sweep: the push-recovery map: the largest push each controller survives, by direction and
squat phase, next to the capture-point bound.

    apc_sweep [--output runs/sweep] [--workers 2] [--quick] [--controllers id,orthogonal,...]
              [--phases start,mid_descent,bottom] [--directions 8] [--resolution 0.25]
              [--scenario FILE] [--push-link trunk] [--snapshot fork|restore]
              [--verify-ros N] [--verify-only] [--list]

For each controller variant (``id``; ``apc`` with every projection method the controller
offers, each also with the disturbance estimate when the controller has that option), each
phase of the squat and each horizontal direction, the largest push force at the trunk
(0.125 s) the robot survives (:mod:`apc_controller.survival`) is found by bisection on a grid
of ``resolution`` newtons: the reported force ``F`` survived and ``F + resolution`` failed,
both simulated. The bracket starts at ``[0, 3 × capture-point bound]`` and doubles while the
upper end survives. Each result is also given as a fraction of the capture-point bound
(:mod:`apc_controller.capture_point`; ``fraction`` of the impulse bound, ``fraction_finite`` of
the finite-duration bound).

Speed: the squat up to the push is the same for every force and direction, so it is simulated
once per (controller, phase); each trial continues from that instant (``--snapshot fork``: the
process is forked there; ``restore``: PyBullet ``saveBullet``/``restoreState`` into a reset
simulator plus the pre-push states replayed into a fresh controller, see
:class:`PushTrialRunner`) and runs only from the push on, stopping as soon as the tilt or touch
check has failed. A trial is bit-identical to the whole run from t = 0 with
:func:`~apc_controller.loop.run_offline` (tested). Points run in ``--workers`` processes.

Phases (from the reference trajectory, rounded to the step): ``start`` = 1.0 s (the crouch has
started, 12 % of the descent for the paper's squat), ``mid_descent`` = when θ(t) is half-way
down (1.59 s), ``bottom`` = half the period (2.5 s, at rest at the lowest pose).

Outputs in ``--output``: ``sweep.json`` (settings, bounds, per controller/phase/direction the
force, the fractions and the verdict numbers), ``polar_<phase>.png`` (all controllers and the
bounds), ``sweep.md`` (tables with the best variant per direction and phase, the targets).
``--verify-ros N`` re-runs N points through the ROS stack (``apc_bringup`` with a generated
scenario, read back from its bag) at the found force and at +0.5 N, and compares the verdicts
and the joint trajectories (up to the failure) with the offline runs of the same pushes; a
bringup that fails is reported with its reason, the sweep's results stay.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import multiprocessing as mp
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as p
import yaml

from apc_controller import controller as controller_module
from apc_controller.capture_point import (
    DEFAULT_PUSH_DURATION,
    phase_bounds,
    reference_com_velocity,
)
from apc_controller.controller import (
    ApcController,
    ControllerConfig,
    ControllerCounters,
    RobotState,
)
from apc_controller.errors import ApcError, ConfigError
from apc_controller.loop import OfflineLog, logged_zmp
from apc_controller.paths import share_file
from apc_controller.scenario import Scenario
from apc_controller.survival import SurvivalConfig, SurvivalVerdict, survives
from sim_bridge.push import Push
from sim_bridge.simulator import SimConfig, Simulator

__all__ = [
    "ControllerVariant",
    "PointResult",
    "PushTrialRunner",
    "SweepSettings",
    "available_variants",
    "default_phases",
    "find_max_force",
    "main",
    "run_sweep",
    "write_outputs",
]

SCHEMA = "apc_sweep/1"
ESTIMATE_PARAMETER = "apc.use_disturbance_estimate"
DEFAULT_PHASES = ("start", "mid_descent", "bottom")
QUICK_DIRECTIONS = (0.0, 90.0)
QUICK_CONTROLLERS = ("id", "orthogonal")
VERIFY_EXTRA_FORCE = 0.5  # [N] the "fails" point of --verify-ros, above the found force
VERIFY_MARGIN = 0.5  # [s] ROS runs go this long past the recovery check time


def _log(message: str) -> None:
    print(f"[apc_sweep] {message}", flush=True)


# -- controllers -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ControllerVariant:
    """One controller of the map.

    Attributes:
        name: ``id``, ``<method>`` or ``<method>+est``.
        mode: ``id`` or ``apc``.
        method: projection method (``apc`` only).
        estimate: disturbance estimate on/off; None when the controller has no such option.
    """

    name: str
    mode: str
    method: str | None = None
    estimate: bool | None = None

    def apply(self, base: ControllerConfig) -> ControllerConfig:
        """``base`` with this variant's mode, method and estimate flag."""
        changes: dict[str, Any] = {"mode": self.mode}
        if self.method is not None:
            changes["apc_method"] = self.method
        field_name = estimate_field()
        if field_name is not None:
            changes[field_name] = bool(self.estimate)
        return replace(base, **changes)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def method_choices() -> tuple[str, ...]:
    """Projection methods the controller accepts now (its ``apc.method`` parameter choices)."""
    for spec in controller_module.PARAMETERS:
        if spec.name == "apc.method" and spec.choices:
            return tuple(spec.choices)
    return tuple(getattr(controller_module, "METHODS", ("orthogonal",)))


def estimate_field() -> str | None:
    """The ControllerConfig field of ``apc.use_disturbance_estimate``; None if it does not exist."""
    names = {f.name for f in fields(ControllerConfig)}
    for spec in controller_module.PARAMETERS:
        if spec.name == ESTIMATE_PARAMETER and spec.field in names:
            return spec.field
    return None


def available_variants() -> list[ControllerVariant]:
    """``id``, then ``apc`` with every method, each with and without the estimate if it exists.

    ``id`` never projects, so the estimate (which only enters the ZMP-plane) does not change it
    and ``id`` is swept once.
    """
    has_estimate = estimate_field() is not None
    out = [ControllerVariant("id", "id", None, False if has_estimate else None)]
    for method in method_choices():
        out.append(ControllerVariant(method, "apc", method, False if has_estimate else None))
        if has_estimate:
            out.append(ControllerVariant(f"{method}+est", "apc", method, True))
    return out


# -- phases and directions ---------------------------------------------------------------------


def default_phases(config: ControllerConfig, dt: float = 0.001) -> dict[str, float]:
    """Push times [s] of the three phases, from the configuration's squat (on the step grid).

    ``start`` 1.0 s; ``mid_descent`` when θ(t) = θ0 + depth / 2 on the way down (the squat
    profile ``s = (1 - cos u)² / 4`` is 1/2 at ``cos u = 1 - √2``); ``bottom`` at half the
    period. For a ``hold`` trajectory the pose does not change and the times only differ.
    """
    period = config.squat_period
    u = math.acos(1.0 - math.sqrt(2.0))
    raw = {"start": 1.0, "mid_descent": u / (2.0 * math.pi) * period, "bottom": 0.5 * period}
    return {name: round(t / dt) * dt for name, t in raw.items()}


def direction_angles(count: int) -> tuple[float, ...]:
    """``count`` directions [deg] evenly spaced from 0 (+x, forward) towards +y (left)."""
    if count < 1:
        raise ConfigError(f"directions={count} must be >= 1")
    return tuple(round(360.0 * i / count, 6) for i in range(count))


# -- settings ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepSettings:
    """Everything that defines a sweep (written into sweep.json).

    Attributes:
        scenario: the base scenario (sim and controller settings; its pushes are ignored).
        controllers: variant names to sweep (``available_variants`` names).
        phases: phase name -> push start time [s].
        directions: push directions [deg] from +x towards +y.
        push_link: the pushed link.
        push_offset: application point in the link frame [m].
        push_duration: [s].
        resolution: force grid step of the bisection [N] (> 0).
        bracket_factor: first upper bracket = this × the capture-point bound (> 0).
        max_force: largest force tried [N] (also the simulator's ``max_push_force`` here).
        survival: the survival thresholds.
    """

    scenario: str
    controllers: tuple[str, ...]
    phases: Mapping[str, float]
    directions: tuple[float, ...]
    push_link: str = "trunk"
    push_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    push_duration: float = DEFAULT_PUSH_DURATION
    resolution: float = 0.25
    bracket_factor: float = 3.0
    max_force: float = 200.0
    survival: SurvivalConfig = field(default_factory=SurvivalConfig)

    def __post_init__(self) -> None:
        for name in ("resolution", "bracket_factor", "max_force", "push_duration"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"{name}={value} must be > 0")
        if not self.controllers:
            raise ConfigError("controllers=() must name at least one controller")
        if not self.phases or not self.directions:
            raise ConfigError("a sweep needs at least one phase and one direction")

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["phases"] = dict(self.phases)
        out["survival"] = self.survival.to_dict()
        return out


def load_base(scenario: str | Path) -> Scenario:
    """The scenario the sweep varies (its pushes are dropped)."""
    return Scenario.from_file(scenario)


def sweep_sim_config(sim: SimConfig, settings: SweepSettings) -> SimConfig:
    """The scenario's simulator settings, with a push limit that admits every tried force."""
    return replace(sim, max_push_force=max(sim.max_push_force, settings.max_force), gui=False)


# -- one trial ---------------------------------------------------------------------------------


class _Recorder:
    """Preallocated per-step arrays, filled like :func:`apc_controller.loop.run_offline`."""

    def __init__(self, steps: int, n: int) -> None:
        self.t = np.zeros(steps)
        self.q, self.v, self.q_ref, self.tau = (np.zeros((steps, n)) for _ in range(4))
        self.zmp_measured, self.zmp_model, self.zmp_contact = (
            np.zeros((steps, 2)) for _ in range(3)
        )
        self.active = np.zeros(steps, dtype=bool)
        self.saturated = np.zeros((steps, n), dtype=bool)
        self.status = np.empty(steps, dtype=object)
        self.foot_tilt = np.zeros(steps)
        self.fallen = np.zeros(steps, dtype=bool)
        self.push_force = np.zeros((steps, 3))
        self.step_time = np.zeros(steps)
        self.states: list[RobotState] = []  # what the controller was given, row by row
        self.count = 0

    NAMES = (
        "t", "q", "v", "q_ref", "tau", "zmp_measured", "zmp_model", "active", "saturated",
        "status", "foot_tilt", "fallen", "push_force", "zmp_contact", "step_time",
    )  # fmt: skip

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name)[: self.count] for name in self.NAMES}


def _closed_loop(
    sim: Simulator,
    controller: ApcController,
    obs: Any,
    first_step: int,
    steps: int,
    stop: Callable[[Any], bool] | None,
) -> tuple[_Recorder, Any]:
    """Run ``steps`` rows from observation ``obs`` (absolute step ``first_step``).

    The state's time is ``(first_step + j) * dt``, bit-equal to ``obs.time`` of a run from 0.
    Returns the recorder and the observation after the last stepped row.
    """
    dt = sim.dt
    n = len(controller.config.joints)
    rec = _Recorder(steps, n)
    min_fz = controller.config.min_normal_force
    clock = time.perf_counter
    for j in range(steps):
        t_k = (first_step + j) * dt
        state = RobotState(t_k, obs.q, obs.v, obs.foot_wrench, obs.ankle_wrench)
        rec.states.append(state)
        t0 = clock()
        cmd = controller.step(state)
        rec.step_time[j] = clock() - t0
        rec.t[j] = t_k
        rec.q[j], rec.v[j], rec.q_ref[j], rec.tau[j] = obs.q, obs.v, cmd.q_ref, cmd.tau
        rec.zmp_measured[j], rec.zmp_model[j] = cmd.zmp_measured, cmd.zmp_model
        rec.zmp_contact[j] = logged_zmp(obs.foot_wrench, min_fz)
        rec.active[j], rec.saturated[j], rec.status[j] = (
            cmd.projection_active,
            cmd.saturated,
            cmd.status,
        )
        rec.foot_tilt[j], rec.fallen[j], rec.push_force[j] = (
            obs.foot_tilt,
            obs.fallen,
            obs.push_force,
        )
        rec.count = j + 1
        if stop is not None and stop(obs):
            break
        obs = sim.step(cmd.tau)
    return rec, obs


SNAPSHOTS = ("fork", "restore")


def default_snapshot() -> str:
    """``fork`` where the OS has it (exact for any controller state), else ``restore``."""
    return "fork" if hasattr(os, "fork") else "restore"


class PushTrialRunner:
    """Pushes of one controller at one phase, each from the same pre-push state.

    The squat from t = 0 to the push start is simulated once at construction. Each trial then
    continues from that instant, by one of two snapshot methods:

    * ``fork``: the runner's process is forked at the push instant; the child schedules the
      push (absolute time), runs the trial and sends back the rows. Simulator and controller
      are copied by the OS, bit for bit, whatever state they hold (filters, solver warm
      starts), and the parent never advances.
    * ``restore``: the physics state is saved to a file (``saveBullet``) once; a trial resets
      the simulator (time 0, pushes cleared), restores the state (``restoreState``), schedules
      the push at the simulator's step 0 (= the absolute push step), and replays the recorded
      pre-push states into a fresh controller so that it holds what it held at the push
      (a deep copy of the controller is *not* faithful: the model's read-only views of its
      buffers come out as detached arrays). The controller is given the absolute time.

    Either way a trial equals the whole run from t = 0 bit for bit (tested), and its log covers
    the run from t = 0 (pre-push rows shared).

    Args:
        sim_config: simulator settings.
        controller_config: controller settings.
        push_time: push start [s] (rounded to the step).
        survival: survival thresholds (the recovery time sets the trial length).
        push_link, push_offset, push_duration: the push besides its force.
        snapshot: ``fork`` or ``restore`` (default: :func:`default_snapshot`).

    Raises:
        ConfigError: mismatched joints, a push time before the first step, an unknown snapshot.
    """

    def __init__(
        self,
        sim_config: SimConfig,
        controller_config: ControllerConfig,
        push_time: float,
        survival: SurvivalConfig,
        push_link: str = "trunk",
        push_offset: Sequence[float] = (0.0, 0.0, 0.0),
        push_duration: float = DEFAULT_PUSH_DURATION,
        snapshot: str | None = None,
    ) -> None:
        if tuple(sim_config.joint_names) != controller_config.joints:
            raise ConfigError(
                f"sim joint_names {list(sim_config.joint_names)} must equal controller joints "
                f"{list(controller_config.joints)}"
            )
        snapshot = snapshot or default_snapshot()
        if snapshot not in SNAPSHOTS or (snapshot == "fork" and not hasattr(os, "fork")):
            raise ConfigError(
                f"snapshot={snapshot!r} must be one of {list(SNAPSHOTS)} (fork needs POSIX)"
            )
        self.snapshot = snapshot
        self.sim_config = sim_config
        self.controller_config = controller_config
        self.survival = survival
        self.dt = sim_config.time_step
        self.push_step = int(round(push_time / self.dt))
        if self.push_step < 1:
            raise ConfigError(f"push_time={push_time} s must be at least one step")
        self.push_time = self.push_step * self.dt
        self.push_link = push_link
        self.push_offset = tuple(float(x) for x in push_offset)
        self.push_duration = float(push_duration)
        self.trials = 0
        self._dir: Path | None = None
        self._sim: Simulator | None = Simulator(sim_config)
        try:
            self._controller = ApcController(controller_config)
            obs = self._sim.reset()
            pre, self._obs = _closed_loop(self._sim, self._controller, obs, 0, self.push_step, None)
            self._pre_arrays = pre.arrays()
            self._pre_states: list[RobotState] = pre.states
            if snapshot == "restore":
                self._dir = Path(tempfile.mkdtemp(prefix="apc_sweep_"))
                self._state_file = str(self._dir / "prepush.bullet")
                p.saveBullet(self._state_file, physicsClientId=self._sim.client_id)
        except Exception:
            self.close()
            raise

    def push(self, force: Sequence[float]) -> Push:
        """The push with this force (3,) [N] in world axes, at the runner's absolute time."""
        return Push(
            self.push_link, tuple(force), self.push_offset, self.push_time, self.push_duration
        )

    def trial_steps(self) -> int:
        """Rows from the push start to the recovery check time, both included."""
        end = self.push(np.zeros(3)).end_step(self.dt)
        check = end + int(round(self.survival.recovery_time / self.dt))
        return check - self.push_step + 1

    def trial(
        self, force: Sequence[float], early_stop: bool = True
    ) -> tuple[SurvivalVerdict, OfflineLog]:
        """Push with ``force`` (3,) [N] world and judge the run.

        Args:
            force: push force in world axes [N].
            early_stop: end the run on the first step that clearly fails (tilt or touch).

        Returns:
            (the verdict, the log from t = 0).

        Raises:
            ApcError: the forked trial died (the message carries its traceback).
        """
        if self._sim is None:
            raise ApcError("this PushTrialRunner is closed")
        if self.snapshot == "fork":
            post, counters = self._forked(force, early_stop)
        else:
            post, counters = self._restored(force, early_stop)
        self.trials += 1
        joined = {k: np.concatenate([self._pre_arrays[k], post[k]]) for k in post}
        log = OfflineLog(mode=self.controller_config.mode, dt=self.dt, counters=counters, **joined)
        return survives(log, self.push(force), self.survival), log

    def _stop(self, early_stop: bool) -> Callable[[Any], bool] | None:
        if not early_stop:
            return None
        clearly_failed = self.survival.clearly_failed
        return lambda o: clearly_failed(o.foot_tilt, o.fallen)

    def _continue(
        self, sim: Simulator, controller: ApcController, obs: Any, early_stop: bool
    ) -> tuple[dict[str, np.ndarray], ControllerCounters]:
        rec, _ = _closed_loop(
            sim, controller, obs, self.push_step, self.trial_steps(), self._stop(early_stop)
        )
        return rec.arrays(), controller.counters

    def _forked(
        self, force: Sequence[float], early_stop: bool
    ) -> tuple[dict[str, np.ndarray], ControllerCounters]:
        read_fd, write_fd = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: run, send, leave without cleanup (the parent owns it all)
            code = 0
            try:
                os.close(read_fd)
                sim = self._sim
                sim.add_push(self.push(force))
                # observe() again: the same state, now with the push scheduled on this step.
                payload: Any = self._continue(sim, self._controller, sim.observe(), early_stop)
            except BaseException:  # everything goes back to the parent
                import traceback

                payload, code = ("error", traceback.format_exc()), 1
            try:
                with os.fdopen(write_fd, "wb") as pipe:
                    pickle.dump(payload, pipe, protocol=pickle.HIGHEST_PROTOCOL)
            finally:
                os._exit(code)
        os.close(write_fd)
        with os.fdopen(read_fd, "rb") as pipe:
            data = pipe.read()
        _, status = os.waitpid(pid, 0)
        try:
            payload = pickle.loads(data)
        except Exception as exc:
            raise ApcError(f"forked trial died (wait status {status}) without a result") from exc
        if isinstance(payload, tuple) and len(payload) == 2 and payload[0] == "error":
            raise ApcError(f"forked trial failed:\n{payload[1]}")
        return payload

    def _restored(
        self, force: Sequence[float], early_stop: bool
    ) -> tuple[dict[str, np.ndarray], ControllerCounters]:
        sim = self._sim
        sim.reset()
        p.restoreState(fileName=self._state_file, physicsClientId=sim.client_id)
        sim.add_push(
            Push(self.push_link, tuple(force), self.push_offset, 0.0, self.push_duration)
        )
        controller = ApcController(self.controller_config, self._controller.model)
        for state in self._pre_states:
            controller.step(state)
        return self._continue(sim, controller, sim.observe(), early_stop)

    def close(self) -> None:
        """Free the simulator and the saved state. Idempotent."""
        if self._sim is not None:
            self._sim.close()
            self._sim = None
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None

    def __enter__(self) -> PushTrialRunner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- bisection ---------------------------------------------------------------------------------


@dataclass
class PointResult:
    """The largest survived force of one (controller, phase, direction).

    Attributes:
        force: largest survived force on the grid [N] (0 if even no push fails).
        fail_force: the failing force just above (``force + resolution``) [N]; None if every
            force up to ``max_force`` survived (``capped``).
        verdict: verdict at ``force``; fail_verdict: at ``fail_force`` (None if capped).
        trials: number of simulated pushes, forces tried in order.
        capped: ``max_force`` survived.
        baseline_failed: the run without a push already fails (force 0 reported).
    """

    force: float
    fail_force: float | None
    verdict: SurvivalVerdict
    fail_verdict: SurvivalVerdict | None
    trials: list[float]
    capped: bool = False
    baseline_failed: bool = False


def find_max_force(
    trial: Callable[[float], SurvivalVerdict],
    bound: float,
    resolution: float,
    bracket_factor: float = 3.0,
    max_force: float = 200.0,
) -> PointResult:
    """Bisection on the force grid ``i × resolution`` for the largest survived force.

    Starts from ``[0, ceil(bracket_factor × bound / resolution)]`` and doubles the upper end
    while it survives (up to ``max_force``), then halves the bracket until the surviving and
    the failing index are neighbours. Survival is assumed to be monotonic in the force between
    tried points (every reported pair was simulated).

    Args:
        trial: force magnitude [N] -> verdict.
        bound: capture-point bound [N] of this point (sets the first bracket).
        resolution: grid step [N].
        bracket_factor: first upper end = this × bound.
        max_force: largest force tried [N].
    """
    verdicts: dict[int, SurvivalVerdict] = {}
    tried: list[float] = []

    def test(i: int) -> SurvivalVerdict:
        if i not in verdicts:
            tried.append(i * resolution)
            verdicts[i] = trial(i * resolution)
        return verdicts[i]

    base = test(0)
    if not base.survived:
        return PointResult(0.0, 0.0, base, base, tried, baseline_failed=True)
    top = max(1, int(math.floor(max_force / resolution + 1e-9)))
    lo = 0
    hi = min(top, max(1, int(math.ceil(bracket_factor * bound / resolution - 1e-9))))
    while test(hi).survived:
        lo = hi
        if hi >= top:
            return PointResult(hi * resolution, None, verdicts[hi], None, tried, capped=True)
        hi = min(top, 2 * hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if test(mid).survived:
            lo = mid
        else:
            hi = mid
    return PointResult(lo * resolution, hi * resolution, verdicts[lo], verdicts[hi], tried)


# -- workers -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Job:
    """What every worker needs (pickled once per worker)."""

    sim: SimConfig
    configs: Mapping[str, ControllerConfig]
    settings: SweepSettings
    snapshot: str


_JOB: _Job | None = None
_RUNNERS: OrderedDict[tuple[str, str], PushTrialRunner] = OrderedDict()
_MAX_RUNNERS = 3


def _init_worker(job: _Job) -> None:
    global _JOB
    _JOB = job
    os.environ.setdefault("MPLBACKEND", "Agg")


def _runner(variant: str, phase: str) -> PushTrialRunner:
    key = (variant, phase)
    runner = _RUNNERS.get(key)
    if runner is not None:
        _RUNNERS.move_to_end(key)
        return runner
    job = _JOB
    assert job is not None
    s = job.settings
    runner = PushTrialRunner(
        job.sim, job.configs[variant], s.phases[phase], s.survival, s.push_link, s.push_offset,
        s.push_duration, job.snapshot,
    )  # fmt: skip
    _RUNNERS[key] = runner
    while len(_RUNNERS) > _MAX_RUNNERS:
        _, old = _RUNNERS.popitem(last=False)
        old.close()
    return runner


def _close_runners() -> None:
    while _RUNNERS:
        _, runner = _RUNNERS.popitem()
        runner.close()


def force_vector(angle_deg: float, magnitude: float) -> tuple[float, float, float]:
    """Horizontal force (3,) [N] of ``magnitude`` along ``angle_deg`` from +x towards +y."""
    a = math.radians(angle_deg)
    return (magnitude * math.cos(a), magnitude * math.sin(a), 0.0)


def _point_task(task: tuple[str, str, float, float]) -> dict[str, Any]:
    """One (variant, phase, direction): bisection; returns a JSON-ready record."""
    variant, phase, angle, bound = task
    job = _JOB
    assert job is not None
    s = job.settings
    t0 = time.perf_counter()
    runner = _runner(variant, phase)
    build = time.perf_counter() - t0

    def trial(force: float) -> SurvivalVerdict:
        return runner.trial(force_vector(angle, force))[0]

    result = find_max_force(trial, bound, s.resolution, s.bracket_factor, s.max_force)
    return {
        "controller": variant,
        "phase": phase,
        "direction_deg": angle,
        "force": result.force,
        "fail_force": result.fail_force,
        "capped": result.capped,
        "baseline_failed": result.baseline_failed,
        "trials": result.trials,
        "verdict": result.verdict.to_dict(),
        "fail_verdict": None if result.fail_verdict is None else result.fail_verdict.to_dict(),
        "wall_time_s": time.perf_counter() - t0,
        "prepush_time_s": build,
        "worker": os.getpid(),
    }


def _run_tasks(
    job: _Job, tasks: list[tuple[str, str, float, float]], workers: int
) -> Iterable[dict[str, Any]]:
    if workers <= 1:
        _init_worker(job)
        try:
            for task in tasks:
                yield _point_task(task)
        finally:
            _close_runners()
        return
    ctx = mp.get_context("spawn")  # no PyBullet or Pinocchio state inherited from the parent
    with ctx.Pool(workers, initializer=_init_worker, initargs=(job,)) as pool:
        yield from pool.imap_unordered(_point_task, tasks, chunksize=1)


# -- the sweep ---------------------------------------------------------------------------------


def _variant_table() -> dict[str, ControllerVariant]:
    return {v.name: v for v in available_variants()}


def capture_point_table(
    base: ControllerConfig, settings: SweepSettings
) -> dict[str, dict[str, Any]]:
    """Per phase: the time, pose numbers and the bound of each direction (JSON-ready)."""
    model = base.make_model()
    out: dict[str, dict[str, Any]] = {}
    for phase, t in settings.phases.items():
        bounds = phase_bounds(
            base, t, [math.radians(a) for a in settings.directions], settings.push_duration, model
        )
        v = reference_com_velocity(base, t, model)
        first = bounds[0]
        out[phase] = {
            "time": t,
            "mass": first.mass,
            "com": list(first.com),
            "com_height": first.com_height,
            "omega": first.omega,
            "reference_com_velocity": [float(v[0]), float(v[1])],
            "capture_point_shift_neglected": float(np.hypot(*v) / first.omega),
            "directions": {
                _key(a): b.to_dict() for a, b in zip(settings.directions, bounds, strict=True)
            },
        }
    return out


def _key(angle: float) -> str:
    return f"{angle:g}"


def provenance() -> dict[str, Any]:
    """The source the sweep ran: git commit and the modified or new files of the package (the
    map is only as final as the controller it measured)."""
    root = Path(__file__).resolve().parents[1]
    out: dict[str, Any] = {"python": sys.version.split()[0]}
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10
        )
        status = subprocess.run(
            ["git", "status", "--porcelain", "--", "apc_controller", "sim_bridge", "urdf"],
            cwd=root, capture_output=True, text=True, timeout=10,
        )  # fmt: skip
    except (OSError, subprocess.TimeoutExpired):
        return out
    if commit.returncode == 0:
        out["git_commit"] = commit.stdout.strip()
        out["uncommitted"] = [line[3:] for line in status.stdout.splitlines() if line.strip()]
    return out


def _attach_bounds(rec: dict[str, Any], bound: Mapping[str, Any]) -> None:
    """The bounds of a point's direction and the point's force as fractions of them."""

    def fraction(of: float) -> float | None:
        return rec["force"] / of if of > 0 else None

    rec["bound"] = bound["force"]
    rec["bound_finite"] = bound["force_finite"]
    rec["bound_torque"] = bound["force_torque"]
    rec["fraction"] = fraction(bound["force"])
    rec["fraction_finite"] = fraction(bound["force_finite"])
    rec["fraction_torque"] = fraction(bound["force_torque"])


def refresh_bounds(doc: dict[str, Any]) -> None:
    """Recompute the capture-point table of a sweep.json document with this code, and every
    point's fractions (the trials are not re-run: the bounds are analytic)."""
    s = doc["settings"]
    settings = SweepSettings(
        scenario=s["scenario"],
        controllers=tuple(doc["results"]),
        phases=dict(s["phases"]),
        directions=tuple(s["directions"]),
        push_duration=s["push_duration"],
    )
    bounds = capture_point_table(load_base(settings.scenario).controller, settings)
    doc["capture_point"] = bounds
    for phase, key, recs in _points(doc):
        for rec in recs.values():
            _attach_bounds(rec, bounds[phase]["directions"][key])


def run_sweep(
    settings: SweepSettings,
    workers: int = 2,
    progress: Callable[[str], None] = _log,
    snapshot: str | None = None,
) -> dict[str, Any]:
    """Run the whole map; returns the sweep.json document.

    Args:
        settings: what to sweep.
        workers: worker processes (1: in this process).
        progress: called with one line per finished point.
        snapshot: how trials restart from the push instant (:class:`PushTrialRunner`).

    Raises:
        ConfigError: an unknown controller or a bad scenario.
    """
    t_start = time.perf_counter()
    source = provenance()  # before the run: the code that is measured
    scenario = load_base(settings.scenario)
    table = _variant_table()
    unknown = [c for c in settings.controllers if c not in table]
    if unknown:
        raise ConfigError(f"unknown controller(s) {unknown}; available: {list(table)}")
    sim = sweep_sim_config(scenario.sim, settings)
    survival = replace(settings.survival, sim_fall_tilt_deg=sim.fall_tilt_deg)
    settings = replace(settings, survival=survival)
    configs = {name: table[name].apply(scenario.controller) for name in settings.controllers}
    bounds = capture_point_table(scenario.controller, settings)
    tasks = [
        (name, phase, angle, bounds[phase]["directions"][_key(angle)]["force"])
        for name in settings.controllers
        for phase in settings.phases
        for angle in settings.directions
    ]
    progress(
        f"{len(tasks)} points: {len(settings.controllers)} controllers x {len(settings.phases)} "
        f"phases x {len(settings.directions)} directions, resolution {settings.resolution:g} N, "
        f"{workers} worker(s)"
    )
    results: dict[str, dict[str, dict[str, Any]]] = {
        name: {phase: {} for phase in settings.phases} for name in settings.controllers
    }
    trials = 0
    snapshot = snapshot or default_snapshot()
    job = _Job(sim, configs, settings, snapshot)
    for done, rec in enumerate(_run_tasks(job, tasks, workers), start=1):
        _attach_bounds(rec, bounds[rec["phase"]]["directions"][_key(rec["direction_deg"])])
        rec["tilt_target_met"] = rec["verdict"]["max_tilt_deg"] < survival.target_tilt_deg
        results[rec["controller"]][rec["phase"]][_key(rec["direction_deg"])] = rec
        trials += len(rec["trials"])
        elapsed = time.perf_counter() - t_start
        frac = "n/a" if rec["fraction"] is None else f"{rec['fraction']:.2f}"
        progress(
            f"{done}/{len(tasks)} {rec['controller']:>20s} {rec['phase']:<11s} "
            f"{rec['direction_deg']:5.0f} deg: {rec['force']:6.2f} N ({frac} of "
            f"{rec['bound']:.2f} N), {len(rec['trials'])} trials in {rec['wall_time_s']:.1f} s"
            f" [{elapsed:.0f} s]"
        )
    wall = time.perf_counter() - t_start
    doc = {
        "schema": SCHEMA,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "wall_time_s": wall,
        "workers": workers,
        "snapshot": snapshot,
        "trials": trials,
        "source": source,
        "settings": settings.to_dict(),
        "controllers": {name: table[name].to_dict() for name in settings.controllers},
        "capture_point": bounds,
        "results": results,
    }
    doc["summary"] = summarize(doc)
    progress(f"done: {len(tasks)} points, {trials} trials in {wall:.1f} s wall time")
    return doc


# -- summary, table, plots ---------------------------------------------------------------------


def _points(doc: Mapping[str, Any]) -> Iterable[tuple[str, str, dict[str, Any]]]:
    for phase in doc["settings"]["phases"]:
        for angle in doc["settings"]["directions"]:
            yield phase, _key(angle), {
                c: doc["results"][c][phase][_key(angle)] for c in doc["results"]
            }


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
        per[c] = {
            "min_fraction": min(fr) if fr else None,
            "mean_fraction": float(np.mean(fr)) if fr else None,
            "min_fraction_torque": min(ft) if ft else None,
            "mean_fraction_torque": float(np.mean(ft)) if ft else None,
            "mean_force": float(np.mean([r["force"] for r in recs])) if recs else None,
            "max_tilt_deg_survived": max(r["verdict"]["max_tilt_deg"] for r in recs)
            if recs
            else None,
            "points_tilt_target_met": sum(bool(r["tilt_target_met"]) for r in recs),
            "points": len(recs),
        }
    best_at: dict[str, dict[str, list[str]]] = {}
    for phase, key, recs in _points(doc):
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
    recs_best = [recs[best] for _, _, recs in _points(doc)]  # phase, then direction order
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
    if "id" in doc["results"]:
        worse = [
            f"{phase}/{key}"
            for phase, key, recs in _points(doc)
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
        f"{doc['wall_time_s']:.0f} s with {doc['workers']} worker(s), {doc['trials']} trials.",
        "",
    ]
    best = summary["best_per_point"]
    for phase, t in s["phases"].items():
        cp = doc["capture_point"][phase]
        lines += [
            f"## {phase} (push at t = {t:g} s, z_c = {cp['com_height']:.3f} m, "
            f"ω = {cp['omega']:.2f} 1/s)",
            "",
            "| dir [°] | bound [N] | τ-bound [N] | " + " | ".join(controllers) + " | best |",
            "|---:|---:|---:|" + "---:|" * len(controllers) + "---|",
        ]
        for angle in s["directions"]:
            key = _key(angle)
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
                + " | ".join(cells)
                + f" | {', '.join(best[phase][key])} |"
            )
        lines.append("")
    lines += [
        "## Per controller",
        "",
        "| controller | min fraction | mean fraction | min / mean of τ-bound "
        "| mean force [N] | max tilt [°] | tilt < target |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for c in summary["ranking"]:
        r = summary["per_controller"][c]

        def num(x: float | None, fmt: str = ".2f") -> str:
            return "n/a" if x is None else format(x, fmt)

        lines.append(
            f"| {c} | {num(r['min_fraction'])} | {num(r['mean_fraction'])} | "
            f"{num(r.get('min_fraction_torque'))} / {num(r.get('mean_fraction_torque'))} | "
            f"{num(r['mean_force'])} | {num(r['max_tilt_deg_survived'])} | "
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
            f"0.9 at {len(below_t)} of {len(list(_points(doc)))} points"
            + (f" ({', '.join(below_t)})" if below_t else "")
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


def _torque_cell(bound: Mapping[str, Any]) -> str:
    """The τ-bound [N], with the ankle joint that sets it (none: the sole does)."""
    if "force_torque" not in bound:
        return "n/a"
    by = bound.get("limited_by", "sole")
    return f"{bound['force_torque']:.2f}" + ("" if by == "sole" else f" ({by})")


def plot_polar(doc: Mapping[str, Any], phase: str, path: Path) -> None:
    """Polar plot of one phase: every controller's force and the two capture-point bounds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = doc["settings"]
    angles = list(s["directions"])
    keys = [_key(a) for a in angles]
    theta = np.radians(angles + angles[:1])
    fig = plt.figure(figsize=(8.5, 6.5))
    ax = fig.add_axes((0.07, 0.08, 0.6, 0.8), projection="polar")
    cp = doc["capture_point"][phase]["directions"]
    for name, style in (("force", "k--"), ("force_finite", "k:")):
        vals = [cp[k][name] for k in keys]
        label = "capture-point bound (impulse)" if name == "force" else "bound (finite push)"
        ax.plot(theta, vals + vals[:1], style, linewidth=2, label=label)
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


# -- through the ROS stack ---------------------------------------------------------------------


def _nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return out


def verify_scenario(
    base_path: str | Path,
    variant: ControllerVariant,
    push: Push,
    duration: float,
    max_force: float,
) -> dict[str, Any]:
    """A scenario document: the base file with this controller and a single push.

    The base file's sections are kept (so the ROS nodes read what the offline sweep read);
    the controller's ``mode``/``apc.method``/estimate are set, the schedule is replaced by the
    push, the sim's ``max_push_force`` and the disturbance node's ``max_force`` raised to admit
    it (to ``max_force`` [N]) and ``bringup.duration`` set.
    """
    doc = yaml.safe_load(Path(base_path).read_text()) or {}
    doc = copy.deepcopy(doc)
    sim = doc.setdefault("sim", {}).setdefault("ros__parameters", {})
    sim["max_push_force"] = float(max(sim.get("max_push_force", 50.0), max_force))
    ctrl = doc.setdefault("apc_controller", {}).setdefault("ros__parameters", {})
    ctrl["mode"] = variant.mode
    flat: dict[str, Any] = {}
    if variant.method is not None:
        flat["apc.method"] = variant.method
    if estimate_field() is not None:
        flat[ESTIMATE_PARAMETER] = bool(variant.estimate)
    for group, values in _nest(flat).items():
        target = ctrl.setdefault(group, {})
        target.update(values)
    dist = doc.setdefault("disturbance", {}).setdefault("ros__parameters", {})
    # The disturbance node checks the force against its own limit too.
    dist["max_force"] = float(max(dist.get("max_force", 10.0), max_force))
    dist["schedule"] = {
        "names": ["sweep"],
        "sweep": {
            "link": push.link,
            "force": [float(x) for x in push.force],
            "offset": [float(x) for x in push.offset],
            "start": float(push.start),
            "duration": float(push.duration),
        },
    }
    doc.setdefault("bringup", {}).setdefault("ros__parameters", {})["duration"] = float(duration)
    return doc


def _stamp(header: Any) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def log_from_bag(bag_dir: Path, joints: Sequence[str], dt: float) -> OfflineLog:
    """The survival inputs of a ROS run, from its bag (header stamps, reordered by name).

    ``q`` from ``/joint_states``, ``q_ref`` from ``/apc/reference``, the tilt from
    ``/sim/foot_pose`` (rows without all three are dropped); ``fallen`` from the simulator's
    ``/diagnostics`` (``fallen``/``fall_time [s]``), true from the fall time on.

    Raises:
        ApcError: the bag cannot be read or lacks a topic (the message says which).
    """
    from msg_tools.bag import BagReader  # optional until the recorder lands

    topics = ("/joint_states", "/apc/reference", "/sim/foot_pose", "/diagnostics")
    with BagReader(bag_dir) as reader:
        data = reader.read(topics)
    for topic in topics[:3]:
        if not data.get(topic):
            raise ApcError(f"{bag_dir}: no messages on {topic}")

    def by_stamp(topic: str) -> dict[int, Any]:
        return {int(round(_stamp(m.header) / dt)): m for _, m in data[topic]}

    def ordered(msg: Any) -> np.ndarray:
        index = {n: i for i, n in enumerate(msg.name)}
        return np.array([msg.position[index[j]] for j in joints], dtype=float)

    states, refs, poses = by_stamp("/joint_states"), by_stamp("/apc/reference"), by_stamp(
        "/sim/foot_pose"
    )
    steps = sorted(set(states) & set(refs) & set(poses))
    if not steps:
        raise ApcError(f"{bag_dir}: no step with joint state, reference and foot pose")
    fall_time = math.inf
    for _, msg in data.get("/diagnostics", []):
        for status in msg.status:
            if status.name != "sim: simulator":
                continue
            values = {kv.key: kv.value for kv in status.values}
            if values.get("fallen") == "true" and values.get("fall_time [s]"):
                fall_time = min(fall_time, float(values["fall_time [s]"]))
    t = np.array([k * dt for k in steps])
    q = np.array([ordered(states[k]) for k in steps])
    q_ref = np.array([ordered(refs[k]) for k in steps])
    tilt = []
    for k in steps:
        o = poses[k].pose.orientation
        tilt.append(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (o.x * o.x + o.y * o.y)))))
    n, rows = len(joints), len(steps)
    nan2 = np.full((rows, 2), np.nan)
    return OfflineLog(
        mode="ros",
        dt=dt,
        t=t,
        q=q,
        v=np.full((rows, n), np.nan),
        q_ref=q_ref,
        tau=np.full((rows, n), np.nan),
        zmp_measured=nan2,
        zmp_model=nan2.copy(),
        active=np.zeros(rows, dtype=bool),
        saturated=np.zeros((rows, n), dtype=bool),
        status=np.array(["ros"] * rows, dtype=object),
        foot_tilt=np.array(tilt),
        fallen=t >= fall_time - 0.5 * dt,
        push_force=np.zeros((rows, 3)),
        zmp_contact=nan2.copy(),
        step_time=np.zeros(rows),
    )


def _bringup_command() -> list[str]:
    script = Path(sys.executable).with_name("apc_bringup")
    if script.is_file():
        return [str(script)]
    found = shutil.which("apc_bringup")
    return [found] if found else [sys.executable, "-m", "apc_controller.bringup"]


def run_bringup(
    cmd: Sequence[str], run_dir: Path, timeout: float, attempts: int = 2
) -> tuple[str | None, float]:
    """Run one ``apc_bringup`` command; retry once if it fails (its start-up times out on a
    loaded machine). Its output goes to ``run_dir/bringup.log``.

    Returns:
        (None or the reason of the last failure, wall time of the last attempt [s]).
    """
    error: str | None = None
    wall = 0.0
    for attempt in range(attempts):
        shutil.rmtree(run_dir / "run", ignore_errors=True)  # bringup refuses an existing bag
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(list(cmd), capture_output=True, text=True, timeout=timeout)
        except (OSError, subprocess.TimeoutExpired) as exc:
            error = f"apc_bringup did not run: {exc}"
            wall = time.perf_counter() - t0
            continue
        wall = time.perf_counter() - t0
        with open(run_dir / "bringup.log", "a") as log:
            log.write(f"--- attempt {attempt + 1}: {' '.join(cmd)}\n{proc.stdout}{proc.stderr}")
        if proc.returncode == 0:
            return None, wall
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
        error = f"apc_bringup exit {proc.returncode}: " + " | ".join(tail)
        if attempt + 1 < attempts:
            _log(f"  failed ({error[:120]}...), retrying")
    return error, wall


def pick_verify_points(doc: Mapping[str, Any], count: int) -> list[dict[str, Any]]:
    """``count`` points spread over controllers, phases and directions (deterministic)."""
    recs = [
        doc["results"][c][phase][_key(a)]
        for c in doc["results"]
        for phase in doc["settings"]["phases"]
        for a in doc["settings"]["directions"]
    ]
    recs = [r for r in recs if r["fail_force"] is not None and not r["baseline_failed"]]
    if count <= 0 or not recs:
        return []
    step = len(recs) / count
    picked = []
    for i in range(min(count, len(recs))):
        picked.append(recs[int(i * step + 0.37 * step) % len(recs)])  # spread, not all at 0°
    return picked


def verify_ros(
    doc: dict[str, Any], count: int, output: Path, timeout_factor: float = 6.0
) -> dict[str, Any]:
    """Re-run ``count`` points through ``apc_bringup`` at F (expect survive) and F + 0.5 N
    (expect fail); compare with the offline verdicts of the same pushes. Never raises: a
    failing bringup or an unreadable bag is reported per run with its reason."""
    settings = doc["settings"]
    survival = SurvivalConfig(**settings["survival"])
    scenario = load_base(settings["scenario"])
    sim = replace(
        scenario.sim, max_push_force=max(scenario.sim.max_push_force, settings["max_force"])
    )
    table = _variant_table()
    out_root = output / "verify_ros"
    out_root.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    failures: list[str] = []
    cmd0 = _bringup_command()
    for i, rec in enumerate(pick_verify_points(doc, count)):
        variant = table.get(rec["controller"])
        if variant is None:
            failures.append(f"{rec['controller']}: not available any more")
            continue
        config = variant.apply(scenario.controller)
        phase_t = settings["phases"][rec["phase"]]
        with PushTrialRunner(
            sim, config, phase_t, survival, settings["push_link"], settings["push_offset"],
            settings["push_duration"],
        ) as runner:  # fmt: skip
            forces = (("found", rec["force"]), ("above", rec["force"] + VERIFY_EXTRA_FORCE))
            for label, force in forces:
                vec = force_vector(rec["direction_deg"], force)
                offline, off_log = runner.trial(vec, early_stop=False)
                push = runner.push(vec)
                # 0.5 s past the check time: a bag may lose its last messages at shutdown.
                check = push.end_step(runner.dt) * runner.dt + survival.recovery_time
                duration = check + VERIFY_MARGIN
                row: dict[str, Any] = {
                    "controller": rec["controller"],
                    "phase": rec["phase"],
                    "direction_deg": rec["direction_deg"],
                    "force": force,
                    "which": label,
                    "expected": "survive" if label == "found" else "fail",
                    "offline": offline.reason,
                    "offline_verdict": offline.to_dict(),
                }
                run_dir = out_root / f"{i:02d}_{rec['controller']}_{rec['phase']}_"
                run_dir = Path(f"{run_dir}{rec['direction_deg']:g}_{label}")
                shutil.rmtree(run_dir, ignore_errors=True)
                run_dir.mkdir(parents=True)
                scen_path = run_dir / "scenario.yaml"
                scen = verify_scenario(settings["scenario"], variant, push, duration, force + 1.0)
                scen_path.write_text(yaml.safe_dump(scen, sort_keys=False))
                cmd = [*cmd0, str(scen_path), "--duration", f"{duration:g}", "--output",
                       str(run_dir / "run"), "--mode", variant.mode]  # fmt: skip
                _log(f"ROS {i + 1}/{count} {label}: {' '.join(cmd)}")
                error, wall = run_bringup(cmd, run_dir, timeout_factor * duration + 120.0)
                row["ros_wall_time_s"] = wall
                if error is not None:
                    row["ros"] = "error"
                    row["error"] = error
                    rows.append(row)
                    failures.append(error)
                    continue
                try:
                    ros_log = log_from_bag(run_dir / "run" / "bag", config.joints, runner.dt)
                except Exception as exc:  # missing module, bag or topic: say so, go on
                    row["ros"] = "error"
                    row["error"] = f"cannot read the ROS run's bag: {type(exc).__name__}: {exc}"
                    rows.append(row)
                    failures.append(row["error"])
                    continue
                verdict = survives(ros_log, push, survival)
                row["ros"] = verdict.reason
                row["ros_verdict"] = verdict.to_dict()
                row["agree"] = verdict.survived == offline.survived
                # Compare the trajectories up to the offline failure (after a fall they are
                # chaotic) and up to the check time.
                until = offline.failure_time if offline.failure_time is not None else check
                common = {
                    round(t / runner.dt): i for i, t in enumerate(off_log.t) if t <= until + 1e-9
                }
                pairs = [(common[round(t / runner.dt)], j) for j, t in enumerate(ros_log.t)
                         if round(t / runner.dt) in common]  # fmt: skip
                if pairs:
                    a = off_log.q[[i_ for i_, _ in pairs]]
                    b = ros_log.q[[j for _, j in pairs]]
                    row["max_q_difference"] = float(np.max(np.abs(a - b)))
                    row["compared_steps"] = len(pairs)
                    row["compared_until"] = until
                rows.append(row)
    ran = [r for r in rows if r.get("ros") not in (None, "error")]
    agree = sum(bool(r.get("agree")) for r in ran)
    if not rows:
        summary = "no point to verify"
    elif not ran:
        summary = (
            f"ROS verification unavailable: none of {len(rows)} runs completed "
            f"(first error: {failures[0] if failures else 'unknown'})"
        )
    else:
        summary = (
            f"{agree}/{len(ran)} ROS runs agree with the offline verdict "
            f"({len(rows) - len(ran)} runs failed to run)"
        )
    _log(summary)
    return {"summary": summary, "points": rows, "errors": failures}


# -- command line ------------------------------------------------------------------------------


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="apc_sweep", description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", type=Path, help="base scenario (default: paper_squat.yaml)")
    parser.add_argument("--output", type=Path, default=Path("runs/sweep"), help="output folder")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--controllers", help="comma-separated variants (default: all; --list)")
    parser.add_argument(
        "--phases", help=f"comma-separated phases (default: {','.join(DEFAULT_PHASES)})"
    )
    parser.add_argument("--directions", type=int, default=8, help="number of directions (8)")
    parser.add_argument("--resolution", type=float, help="force resolution [N] (0.25)")
    parser.add_argument("--push-link", default="trunk", help="pushed link (default trunk)")
    parser.add_argument("--bracket", type=float, default=3.0, help="first upper bracket / bound")
    parser.add_argument("--max-force", type=float, default=200.0, help="largest force tried [N]")
    parser.add_argument("--max-tilt-deg", type=float, default=5.0, help="survival: tilt [deg]")
    parser.add_argument("--recovery-time", type=float, default=2.0, help="survival: [s]")
    parser.add_argument("--max-joint-error", type=float, default=0.05, help="survival: [rad]")
    parser.add_argument(
        "--quick", action="store_true",
        help="2 directions (0, 90 deg), phase start, id + orthogonal, resolution 1 N",
    )  # fmt: skip
    parser.add_argument("--verify-ros", type=int, default=0, metavar="N",
                        help="re-run N points through apc_bringup")  # fmt: skip
    parser.add_argument("--verify-only", action="store_true",
                        help="no sweep: verify the points of OUTPUT/sweep.json")  # fmt: skip
    parser.add_argument("--report-only", action="store_true",
                        help="no sweep: recompute the bounds and rewrite the table and plots "
                        "of OUTPUT/sweep.json")  # fmt: skip
    parser.add_argument("--snapshot", choices=SNAPSHOTS, help="trial restart (default: fork)")
    parser.add_argument("--list", action="store_true", help="print controllers and phases, exit")
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error(f"--workers={args.workers} must be >= 1")
    if args.resolution is not None and not args.resolution > 0:
        parser.error(f"--resolution={args.resolution} must be > 0")
    if args.verify_only and args.verify_ros <= 0:
        parser.error("--verify-only needs --verify-ros N")
    if args.report_only and (args.verify_only or args.verify_ros > 0):
        parser.error("--report-only runs nothing: not with --verify-only / --verify-ros")
    return args


def settings_from_args(args: argparse.Namespace) -> SweepSettings:
    """The sweep an argument list asks for (``--quick`` sets the coarse defaults)."""
    scenario = args.scenario or share_file("config/paper_squat.yaml")
    base = load_base(scenario)
    phases_all = default_phases(base.controller, base.sim.time_step)
    names = [v.name for v in available_variants()]
    if args.quick:
        controllers = [c for c in QUICK_CONTROLLERS if c in names]
        phase_names = ["start"]
        directions: tuple[float, ...] = QUICK_DIRECTIONS
        resolution = 1.0
    else:
        controllers = names
        phase_names = list(DEFAULT_PHASES)
        directions = direction_angles(args.directions)
        resolution = 0.25
    if args.controllers:
        controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    if args.phases:
        phase_names = [c.strip() for c in args.phases.split(",") if c.strip()]
    unknown = [ph for ph in phase_names if ph not in phases_all]
    if unknown:
        raise ConfigError(f"unknown phase(s) {unknown}; available: {list(phases_all)}")
    if args.resolution is not None:
        resolution = args.resolution
    return SweepSettings(
        scenario=str(scenario),
        controllers=tuple(controllers),
        phases={ph: phases_all[ph] for ph in phase_names},
        directions=directions,
        push_link=args.push_link,
        resolution=resolution,
        bracket_factor=args.bracket,
        max_force=args.max_force,
        survival=SurvivalConfig(args.max_tilt_deg, args.recovery_time, args.max_joint_error),
    )


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        if args.list:
            scenario = args.scenario or share_file("config/paper_squat.yaml")
            base = load_base(scenario)
            print("controllers:", ", ".join(v.name for v in available_variants()))
            phases = default_phases(base.controller, base.sim.time_step)
            print("phases:", ", ".join(f"{k}={v:g}s" for k, v in phases.items()))
            return 0
        out = args.output
        if args.verify_only or args.report_only:
            path = out / "sweep.json"
            try:
                doc = json.loads(path.read_text())
            except (OSError, ValueError) as exc:
                raise ConfigError(f"cannot read {path}: {exc}") from exc
            if args.report_only:
                refresh_bounds(doc)
        else:
            settings = settings_from_args(args)
            doc = run_sweep(settings, args.workers, snapshot=args.snapshot)
        if args.verify_ros > 0:
            doc["verify_ros"] = verify_ros(doc, args.verify_ros, out)
        doc["summary"] = summarize(doc)
        paths = write_outputs(doc, out)
        _log("wrote " + ", ".join(str(p_) for p_ in paths))
        _log(f"sweep wall time {doc['wall_time_s']:.1f} s")
        print(markdown_table(doc))
    except KeyboardInterrupt:
        _log("interrupted")
        return 130
    except ApcError as exc:
        print(f"[apc_sweep] error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
