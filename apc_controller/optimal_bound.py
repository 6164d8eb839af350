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

crocoddyl and mim-solvers are imported only here (``pip install '.[optimal]'``); the wheels of
crocoddyl 3.2.1 are built against Pinocchio 4.0.0 and crash with 4.1.0 (see setup.py).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from apc_controller.controller import ApcController
from apc_controller.controller_config import ControllerConfig
from apc_controller.loop import closed_loop
from apc_controller.trajectory import Trajectory
from msg_tools.errors import ConfigError, MissingDependencyError
from msg_tools.paths import default_urdf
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


def solvers() -> tuple[Any, Any]:
    """(crocoddyl, mim_solvers), or a MissingDependencyError that says what to install."""
    try:
        import crocoddyl
        import mim_solvers
    except ImportError as exc:
        raise MissingDependencyError(
            f"the optimal push bound needs crocoddyl and mim-solvers ({exc}); install them with "
            "pip install '.[optimal]'"
        ) from exc
    return crocoddyl, mim_solvers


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


def sole_rectangle(config: ControllerConfig) -> tuple[np.ndarray, np.ndarray]:
    """(centre (2,), size (2,)) [m] of the support polygon, which must be an axis-aligned
    rectangle in the sole frame (the wrench cone is one); ConfigError otherwise."""
    pts = np.asarray(config.support_polygon, dtype=float).reshape(-1, 2)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    on_corner = np.all(np.isclose(pts, lo) | np.isclose(pts, hi), axis=1)
    if len(pts) != 4 or not on_corner.all():
        raise ConfigError(
            f"support_polygon={list(config.support_polygon)} must be an axis-aligned rectangle "
            "for the optimal bound"
        )
    return (lo + hi) / 2.0, hi - lo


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
        crocoddyl, _ = solvers()
        self.config = config
        self.prepush = prepush
        self.n_push = config.push_nodes(push_duration)
        self.nodes = self.n_push + int(round(config.recovery / config.node_dt))
        urdf = controller_config.urdf_path or str(default_urdf())
        model = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer())
        names = [model.names[j] for j in range(2, model.njoints)]
        if tuple(names) != tuple(controller_config.joints):
            raise ConfigError(
                f"the URDF's joints {names} must be the controller's "
                f"{list(controller_config.joints)}"
            )
        if not model.existFrame(controller_config.foot_link):
            raise ConfigError(f"foot_link={controller_config.foot_link!r} is not in the URDF")
        foot_id = model.getFrameId(controller_config.foot_link)
        foot = model.frames[foot_id]
        centre, size = sole_rectangle(controller_config)
        model.addFrame(pin.Frame("optimal_bound_sole", foot.parentJoint, foot_id,
                                 foot.placement * pin.SE3(np.eye(3), np.array([*centre, 0.0])),
                                 pin.OP_FRAME))  # fmt: skip
        if not model.existFrame(push_link):
            raise ConfigError(f"push_link={push_link!r} is not a frame of the URDF")
        link = model.getFrameId(push_link)
        offset = np.asarray(push_offset, dtype=float)
        if np.any(offset != 0.0):
            model.addFrame(pin.Frame("optimal_bound_push", model.frames[link].parentJoint, link,
                                     model.frames[link].placement * pin.SE3(np.eye(3), offset),
                                     pin.OP_FRAME))  # fmt: skip
            link = model.getFrameId("optimal_bound_push")
        self.model = model
        self.sole_centre = np.array([centre[0], centre[1], 0.0])
        self.state = crocoddyl.StateMultibody(model)  # after the frames: it holds a copy
        self._sole = model.getFrameId("optimal_bound_sole")
        self._push_frame = link
        self._size = size
        obs = prepush.observation
        self.x0 = np.concatenate([obs.foot_position, obs.foot_orientation, obs.q, np.zeros(6),
                                  obs.v])  # fmt: skip
        data = model.createData()
        pin.framesForwardKinematics(model, data, self.x0[: model.nq])
        self._sole_placement = data.oMf[self._sole].copy()

    def reference(self, node: int) -> np.ndarray:
        """The squat's state at ``node`` (foot where it is at the push, at rest)."""
        q_r, v_r, _ = self.prepush.trajectory.sample(self.prepush.time + node * self.config.node_dt)
        return np.concatenate([self.x0[:7], q_r, np.zeros(6), v_r])

    def problem(self, force: Sequence[float]) -> Any:
        """crocoddyl's shooting problem for the push ``force`` (3,) [N] in world axes."""
        crocoddyl, _ = solvers()
        cfg, state, model = self.config, self.state, self.model
        nu = model.nv - 6
        effort = model.effortLimit[6:]
        cone = crocoddyl.WrenchCone(np.eye(3), self.prepush.friction, np.asarray(self._size), 4,
                                    True, cfg.min_normal_force, 1e9)  # fmt: skip
        big = np.full(6, 1e9)
        limits = (np.concatenate([-big, model.lowerPositionLimit[7:], -big,
                                  -model.velocityLimit[6:]]),
                  np.concatenate([big, model.upperPositionLimit[7:], big,
                                  model.velocityLimit[6:]]))  # fmt: skip
        weights = np.concatenate([np.zeros(6), np.ones(nu), np.zeros(6),
                                  cfg.velocity_weight * np.ones(nu)])  # fmt: skip
        plain = crocoddyl.ActuationModelFloatingBase(state)
        pushed = _PushedActuation(state, self._push_frame, np.asarray(force, dtype=float))

        def node_model(k: int, terminal: bool) -> Any:
            contacts = crocoddyl.ContactModelMultiple(state, nu)
            contacts.addContact("sole", crocoddyl.ContactModel6D(
                state, self._sole, self._sole_placement, pin.LOCAL, nu,
                np.array([0.0, 1.0 / cfg.node_dt])))  # fmt: skip
            costs = crocoddyl.CostModelSum(state, nu)
            x_ref = self.reference(k)
            costs.addCost("state", crocoddyl.CostModelResidual(
                state, crocoddyl.ActivationModelWeightedQuad(weights),
                crocoddyl.ResidualModelState(state, x_ref, nu)), cfg.state_weight)  # fmt: skip
            costs.addCost("torque", crocoddyl.CostModelResidual(
                state, crocoddyl.ResidualModelControl(state, nu)), cfg.control_weight)
            constraints = crocoddyl.ConstraintModelManager(state, nu)
            constraints.addConstraint("limits", crocoddyl.ConstraintModelResidual(
                state, crocoddyl.ResidualModelState(state, nu), *limits))  # fmt: skip
            if terminal:
                tol = np.concatenate([big, np.full(nu, cfg.end_joint_error), big,
                                      np.full(nu, cfg.end_joint_speed)])  # fmt: skip
                constraints.addConstraint("end", crocoddyl.ConstraintModelResidual(
                    state, crocoddyl.ResidualModelState(state, x_ref, nu), -tol, tol))
            else:
                constraints.addConstraint("cone", crocoddyl.ConstraintModelResidual(
                    state, crocoddyl.ResidualModelContactWrenchCone(state, self._sole, cone, nu),
                    cone.lb, cone.ub))  # fmt: skip
                constraints.addConstraint("torque", crocoddyl.ConstraintModelResidual(
                    state, crocoddyl.ResidualModelControl(state, nu), -effort, effort))
            actuation = pushed if k < self.n_push and not terminal else plain
            dam = crocoddyl.DifferentialActionModelContactFwdDynamics(
                state, actuation, contacts, costs, constraints, 0.0, True)
            return crocoddyl.IntegratedActionModelEuler(dam, 0.0 if terminal else cfg.node_dt)

        running = [node_model(k, False) for k in range(self.nodes)]
        problem = crocoddyl.ShootingProblem(self.x0, running, node_model(self.nodes, True))
        return problem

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
        out = np.empty((problem.T, 6))
        for k, data in enumerate(problem.runningDatas):
            f = data.differential.multibody.contacts.contacts["sole"].f
            out[k, :3] = f.linear
            out[k, 3:] = f.angular + np.cross(self.sole_centre, f.linear)
        return out


def _pushed_actuation_class() -> type:
    crocoddyl, _ = solvers()

    class PushedActuation(crocoddyl.ActuationModelAbstract):  # type: ignore[misc, name-defined]
        """Joint torques plus a fixed world force at a frame: ``τ = S u + J(q)ᵀ F``; its
        derivative in q by forward differences on the configuration manifold."""

        def __init__(self, state: Any, frame: int, force: np.ndarray) -> None:
            crocoddyl.ActuationModelAbstract.__init__(self, state, state.nv - 6)
            self._frame, self._force = frame, force
            self._model = state.pinocchio
            self._data = self._model.createData()
            self._S = np.zeros((state.nv, state.nv - 6))
            self._S[6:, :] = np.eye(state.nv - 6)

        def _push(self, q: np.ndarray) -> np.ndarray:
            J = pin.computeFrameJacobian(self._model, self._data, q, self._frame,
                                         pin.LOCAL_WORLD_ALIGNED)  # fmt: skip
            return J[:3].T @ self._force

        def calc(self, data: Any, x: np.ndarray, u: np.ndarray) -> None:
            data.tau[:] = self._S @ u + self._push(x[: self._model.nq])

        def calcDiff(self, data: Any, x: np.ndarray, u: np.ndarray) -> None:  # noqa: N802
            q = x[: self._model.nq]
            base, nv, eps = self._push(q), self._model.nv, 1e-7
            dq = np.zeros(nv)
            for i in range(nv):
                dq[i] = eps
                data.dtau_dx[:, i] = (self._push(pin.integrate(self._model, q, dq)) - base) / eps
                dq[i] = 0.0
            data.dtau_du[:] = self._S

        def commands(self, data: Any, x: np.ndarray, tau: np.ndarray) -> None:
            data.u[:] = tau[6:]

        def torqueTransform(self, data: Any, x: np.ndarray, u: np.ndarray) -> None:  # noqa: N802
            data.Mtau[:] = self._S.T

    return PushedActuation


def _PushedActuation(state: Any, frame: int, force: np.ndarray) -> Any:  # noqa: N802
    """A :class:`PushedActuation` (the class is made on first use: crocoddyl is optional)."""
    global _PUSHED
    if _PUSHED is None:
        _PUSHED = _pushed_actuation_class()
    return _PUSHED(state, frame, force)


_PUSHED: type | None = None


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
    limit = ocp.model.effortLimit[6:]
    obs, seen, applied = prepush.observation, [], np.empty((steps, len(solution.us[0])))
    for j in range(steps):
        k = min(int(j * dt / node_dt + 1e-9), len(solution.us) - 1)
        x = np.concatenate([obs.foot_position, obs.foot_orientation, obs.q, np.zeros(6), obs.v])
        u = solution.us[k] - solution.gains[k] @ ocp.state.diff(solution.xs[k], x)
        applied[j] = np.clip(u, -limit, limit)
        obs = sim.step(applied[j])
        seen.append(obs)
    return seen, applied
