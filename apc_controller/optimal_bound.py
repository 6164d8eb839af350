"""The physical limit of push recovery with the foot kept flat: the largest push that the robot
survives under *any* torques within its effort limits, the push known in advance.

Where :mod:`apc_controller.capture_point` bounds the push with a linear inverted pendulum (a
point mass at constant height, the push at the COM), this module asks the full rigid-body model.
For one push (force [N] in world axes at a point of a link, for a duration [s]) from the state of
the squat at the push instant, an optimal control problem looks for torques that keep the foot
on the ground and bring the robot back to the squat:

* dynamics: the whole robot (Pinocchio, free-flyer at the foot) with a 6-D contact at the sole
  (crocoddyl's contact dynamics: the ground wrench is the contact's Lagrange multiplier), the
  push as a generalised force ``J_p(q)ᵀ F`` on the nodes it lasts;
* on every node: the torques within the effort limits, the ground wrench in the sole's wrench
  cone (normal force ``>= min_normal_force``, the centre of pressure inside the sole rectangle,
  the simulator's friction pyramid ``μ``), the joints within their position and velocity limits
  (URDF);
* at the end of the horizon (``recovery`` [s] after the push ends): every joint within
  ``end_joint_error`` of the squat reference and its velocity within ``end_joint_speed`` of the
  reference's.

The problem is solved with mim-solvers' constrained SQP (CSQP, an ADMM QP inside) on crocoddyl's
shooting problem. A push is *feasible* when the solver reaches a trajectory whose constraint
violation and dynamic gaps are below the tolerances; the largest feasible push is found by
continuation in the force (each solve warm-started from the previous feasible one: coarse
steps, then ``resolution``). A solver that does not converge does not prove a push infeasible,
so the number is a lower bound on the limit of this model, exact to the resolution when the
solver is right; :func:`replay` plays a solution in the simulator (with the solution's own
feedback gains: open-loop the pendulum diverges in a few hundred ms from any mismatch) to check
the model against PyBullet.

Kept flat, the foot cannot tilt: "survived" in :mod:`apc_controller.survival` allows a tilt up to
5°, so a controller that rocks the foot can survive a push above this bound.

The model (the leg on its sole, the push, one node's costs and constraints) is
:class:`~apc_controller.contact_ocp.LegContactModel`, shared with the balance MPC; crocoddyl and
mim-solvers are imported only when a problem is built (``pip install '.[optimal]'``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from apc_controller.contact_ocp import LegContactModel, sole_rectangle, solvers
from apc_controller.controller import ApcController
from apc_controller.controller_config import ControllerConfig
from apc_controller.loop import closed_loop
from apc_controller.trajectory import Trajectory
from msg_tools.errors import ConfigError
from sim_bridge.push import Push
from sim_bridge.simulator import Observation, SimConfig, Simulator

__all__ = [
    "OcpSolution",
    "OptimalBoundConfig",
    "PrePushState",
    "PushOcp",
    "SearchResult",
    "largest_feasible_push",
    "prepush_state",
    "replay",
    "sole_rectangle",
    "solvers",
]


@dataclass(frozen=True)
class OptimalBoundConfig:
    """How the optimal bound is computed.

    Attributes:
        node_dt: time between the problem's nodes [s] (> 0); the push must last a whole number.
        recovery: horizon after the push ends [s] (> 0).
        min_normal_force: smallest normal force of the ground [N] (>= 0).
        end_joint_error: |q - q_ref| of every joint at the horizon's end [rad] (> 0).
        end_joint_speed: |v - v_ref| of every joint at the horizon's end [rad/s] (> 0).
        state_weight: cost weight of the joints' distance to the reference (>= 0).
        velocity_weight: the same for their velocities, relative to ``state_weight`` (>= 0).
        control_weight: cost weight of the torques (>= 0).
        max_iterations: SQP iterations per push (>= 1).
        qp_iterations: ADMM iterations per QP (>= 1).
        constraint_tolerance: largest constraint violation of a feasible push [N, N·m, rad].
        gap_tolerance: largest dynamic gap between nodes of a feasible push.
        coarse_step: force step of the continuation [N] (> 0).
        resolution: force step once the coarse step failed [N] (> 0, <= coarse_step).
        max_force: where the continuation stops [N] (> 0).
    """

    node_dt: float = 0.005
    recovery: float = 1.0
    min_normal_force: float = 1.0
    end_joint_error: float = 0.05
    end_joint_speed: float = 0.05
    state_weight: float = 0.1
    velocity_weight: float = 0.1
    control_weight: float = 1e-3
    max_iterations: int = 100
    qp_iterations: int = 1000
    constraint_tolerance: float = 1e-4
    gap_tolerance: float = 1e-4
    coarse_step: float = 1.0
    resolution: float = 0.25
    max_force: float = 40.0

    def __post_init__(self) -> None:
        positive = ("node_dt", "recovery", "end_joint_error", "end_joint_speed",
                    "constraint_tolerance", "gap_tolerance", "coarse_step", "resolution",
                    "max_force")  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{name}={value!r} must be a finite number > 0")
        for name in ("min_normal_force", "state_weight", "velocity_weight", "control_weight"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name}={value!r} must be a finite number >= 0")
        for name in ("max_iterations", "qp_iterations"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ConfigError(f"{name}={value!r} must be an integer >= 1")
        if self.resolution > self.coarse_step:
            raise ConfigError(
                f"resolution={self.resolution} must be <= coarse_step={self.coarse_step}"
            )

    def push_nodes(self, duration: float) -> int:
        """Nodes a push of ``duration`` [s] lasts; ConfigError unless a whole number."""
        n = round(duration / self.node_dt)
        if n < 1 or abs(n * self.node_dt - duration) > 1e-9:
            raise ConfigError(
                f"push duration {duration} s must be a whole number of node_dt={self.node_dt} s"
            )
        return n


@dataclass(frozen=True)
class PrePushState:
    """The robot at the push instant, as the simulator has it.

    Attributes:
        time: push start [s].
        observation: the simulator's observation of that step.
        trajectory: the squat reference (``sample(t) -> (q, v, a)``).
        friction: the simulator's friction coefficient of sole and ground [-] (the problem's
            friction pyramid).
    """

    time: float
    observation: Observation
    trajectory: Trajectory
    friction: float


def prepush_state(
    sim_config: SimConfig, controller_config: ControllerConfig, push_time: float
) -> tuple[Simulator, PrePushState]:
    """Run the squat under ``controller_config`` up to ``push_time`` [s] (on the step grid).

    Returns:
        (the simulator, stopped at that step: the caller closes it; the state).
    """
    steps = int(round(push_time / sim_config.time_step))
    if steps < 1:
        raise ConfigError(f"push_time={push_time} s must be at least one step")
    sim = Simulator(sim_config)
    try:
        controller = ApcController(controller_config)
        _, obs = closed_loop(sim, controller, sim.reset(), steps)
    except Exception:
        sim.close()
        raise
    return sim, PrePushState(steps * sim_config.time_step, obs, controller.trajectory,
                             sim_config.lateral_friction)


@dataclass
class OcpSolution:
    """What one solve found.

    Attributes:
        force: the push [N] (3,) in world axes.
        feasible: constraint violation and gaps below the tolerances.
        xs: states per node (T + 1, nq + nv): foot pose (xyz, quaternion xyzw), joints, foot
            twist, joint velocities.
        us: torques per node (T, n) [N·m].
        gains: feedback gains per node (T, n, 2 nv): ``u = us - K (x ⊖ xs)``.
        constraint: largest constraint violation; gap: largest dynamic gap.
        iterations: SQP iterations; seconds: wall time of the solve [s].
    """

    force: np.ndarray
    feasible: bool
    xs: np.ndarray
    us: np.ndarray
    gains: np.ndarray
    constraint: float
    gap: float
    iterations: int
    seconds: float

    @property
    def warm(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """(xs, us) as a warm start of the next solve."""
        return list(self.xs), list(self.us)


class PushOcp:
    """The optimal control problem of one push, from a pre-push state.

    Args:
        prepush: the state at the push instant.
        controller_config: the robot (URDF, joints, sole polygon).
        config: how the problem is posed and solved.
        push_link, push_offset: where the push acts (offset in the link frame [m]).
        push_duration: [s].
    """

    def __init__(
        self,
        prepush: PrePushState,
        controller_config: ControllerConfig,
        config: OptimalBoundConfig = OptimalBoundConfig(),
        push_link: str = "trunk",
        push_offset: Sequence[float] = (0.0, 0.0, 0.0),
        push_duration: float = 0.125,
    ) -> None:
        self.config = config
        self.prepush = prepush
        self.n_push = config.push_nodes(push_duration)
        self.nodes = self.n_push + int(round(config.recovery / config.node_dt))
        self.leg = LegContactModel(controller_config, push_link, push_offset)
        self.model = self.leg.model
        self.state = self.leg.state
        self.sole_centre = self.leg.sole_centre
        obs = prepush.observation
        self.x0 = self.leg.state_vector(obs.foot_position, obs.foot_orientation, obs.q, obs.v)
        self._sole_placement = self.leg.sole_placement(self.x0)

    def reference(self, node: int) -> np.ndarray:
        """The squat's state at ``node`` (foot where it is at the push, at rest)."""
        q_r, v_r, _ = self.prepush.trajectory.sample(self.prepush.time + node * self.config.node_dt)
        return self.leg.reference_state(self.x0, q_r, v_r)

    def problem(self, force: Sequence[float]) -> Any:
        """crocoddyl's shooting problem for the push ``force`` (3,) [N] in world axes."""
        crocoddyl, _ = solvers()
        cfg, leg = self.config, self.leg
        pushed = leg.pushed(force)
        weights = {"state_weight": cfg.state_weight, "velocity_weight": cfg.velocity_weight,
                   "control_weight": cfg.control_weight}  # fmt: skip

        def node_model(k: int, terminal: bool) -> Any:
            actuation = pushed if k < self.n_push and not terminal else leg.plain
            model, _ = leg.node(
                self.reference(k), actuation, 0.0 if terminal else cfg.node_dt,
                self._sole_placement, node_dt=cfg.node_dt, friction=self.prepush.friction,
                min_normal_force=cfg.min_normal_force,
                end_tolerance=(cfg.end_joint_error, cfg.end_joint_speed), **weights,
            )  # fmt: skip
            return model

        running = [node_model(k, False) for k in range(self.nodes)]
        return crocoddyl.ShootingProblem(self.x0, running, node_model(self.nodes, True))

    def solve(
        self, force: Sequence[float],
        warm: tuple[list[np.ndarray], list[np.ndarray]] | None = None,
        chunk: int = 5,
    ) -> OcpSolution:
        """Solve for the push ``force`` (3,) [N] world, from ``warm`` (xs, us) or from rest.

        The SQP runs ``chunk`` iterations at a time and stops as soon as the trajectory is
        feasible: the bound needs feasibility, not the optimum of the cost.
        """
        _, mim_solvers = solvers()
        cfg = self.config
        problem = self.problem(force)
        solver = mim_solvers.SolverCSQP(problem)
        solver.termination_tolerance = 1e-6
        solver.max_qp_iters = cfg.qp_iterations
        solver.eps_abs, solver.eps_rel = 1e-6, 0.0
        if warm is None:
            xs = [self.x0] * (problem.T + 1)
            us = list(problem.quasiStatic(xs[:-1]))
        else:
            xs, us = warm
        t0 = time.perf_counter()
        done, feasible = 0, False
        while done < cfg.max_iterations and not feasible:
            solver.solve(list(xs), list(us), min(chunk, cfg.max_iterations - done), False)
            done += min(chunk, cfg.max_iterations - done)
            xs, us = solver.xs, solver.us
            feasible = bool(solver.constraint_norm <= cfg.constraint_tolerance
                            and solver.gap_norm <= cfg.gap_tolerance)  # fmt: skip
        return OcpSolution(
            force=np.asarray(force, dtype=float), feasible=feasible,
            xs=np.array(solver.xs), us=np.array(solver.us),
            gains=np.array([np.array(k) for k in solver.K]),
            constraint=float(solver.constraint_norm), gap=float(solver.gap_norm),
            iterations=done, seconds=time.perf_counter() - t0,
        )  # fmt: skip

    def ground_wrench(self, solution: OcpSolution) -> np.ndarray:
        """The ground wrench on the foot per node (T, 6) [N, N·m] of a solution, at the sole
        origin in sole axes (the package's convention)."""
        problem = self.problem(solution.force)
        problem.calc(list(solution.xs), list(solution.us))
        return np.array([self.leg.ground_wrench(data) for data in problem.runningDatas])


@dataclass
class SearchResult:
    """The continuation's outcome.

    Attributes:
        largest: the largest feasible push [N] (0 if none was).
        first_failed: the first push that failed after it [N] (None: none failed below
            ``max_force``).
        best: the solution at ``largest`` (None if none).
        failed: the solver's last iterate at ``first_failed`` (None if none).
        attempts: (force [N], feasible, iterations, seconds) of every solve.
    """

    largest: float
    first_failed: float | None
    best: OcpSolution | None
    failed: OcpSolution | None
    attempts: list[tuple[float, bool, int, float]] = field(default_factory=list)


def largest_feasible_push(
    solve: Callable[[float, Any], OcpSolution], config: OptimalBoundConfig
) -> SearchResult:
    """Continuation in the force magnitude: ``coarse_step`` up from ``coarse_step`` while the push
    is feasible, then ``resolution`` steps from the last feasible one; each solve starts from
    the last feasible solution (``solve(force, warm)``; warm None at first)."""
    result = SearchResult(0.0, None, None, None)
    force, step, warm = config.coarse_step, config.coarse_step, None
    while force <= config.max_force + 1e-9:
        solution = solve(force, warm)
        result.attempts.append((force, solution.feasible, solution.iterations, solution.seconds))
        if solution.feasible:
            result.largest, result.best, warm = force, solution, solution.warm
            force += step
            continue
        if step > config.resolution:
            step = config.resolution
            force = result.largest + step
            continue
        result.first_failed, result.failed = force, solution
        break
    return result


def replay(
    sim: Simulator, prepush: PrePushState, ocp: PushOcp, solution: OcpSolution,
    push_link: str = "trunk", push_offset: Sequence[float] = (0.0, 0.0, 0.0),
    push_duration: float = 0.125,
) -> tuple[list[Observation], np.ndarray]:
    """Play ``solution`` in ``sim`` (stopped at the pre-push step) with its push, the torques
    held over each node and corrected by the solution's gains from the observed state (the
    foot's twist taken as zero, which the simulator does not observe), clamped to the effort
    limits.

    Returns:
        (the observations of every step, the torques applied (steps, n) [N·m]).
    """
    sim.add_push(Push(push_link, tuple(float(f) for f in solution.force), tuple(push_offset),
                      prepush.time, push_duration))  # fmt: skip
    dt, node_dt = sim.config.time_step, ocp.config.node_dt
    steps = int(round(len(solution.us) * node_dt / dt))
    limit = ocp.leg.effort
    obs, seen, applied = prepush.observation, [], np.empty((steps, len(solution.us[0])))
    for j in range(steps):
        k = min(int(j * dt / node_dt + 1e-9), len(solution.us) - 1)
        x = np.concatenate([obs.foot_position, obs.foot_orientation, obs.q, np.zeros(6), obs.v])
        u = solution.us[k] - solution.gains[k] @ ocp.state.diff(solution.xs[k], x)
        applied[j] = np.clip(u, -limit, limit)
        obs = sim.step(applied[j])
        seen.append(obs)
    return seen, applied
