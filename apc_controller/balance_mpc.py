"""The ``mpc`` balance method: once a push is measured, a receding-horizon optimal control of the
whole leg on its sole takes over from the paper's controller, and hands back when the robot is
at rest on its squat again.

Where the projection methods only correct the tracking acceleration of one step, this plans
for balance over ``horizon`` seconds:

1. **The push, measured.** :class:`PushEstimator`: the whole robot's linear momentum balance
   ``m c̈ = F + f_ground + m g`` gives the external force on it, from the COM's positions of
   the last three states (Pinocchio, foot pose included) and the measured ground force; one
   step late and exact to the simulator's precision (about 0.01 N here), whatever the
   controller does. It is attributed to ``push_link`` (the map pushes the trunk).
2. **The plan.** :class:`BalanceMpc`: from the measured state, the optimal control problem of
   :class:`~apc_controller.contact_ocp.LegContactModel` over ``horizon`` [s] in nodes of
   ``node_dt``: the squat reference in the cost (``terminal_weight`` times heavier at the end),
   the effort limits, the wrench cone of the sole, the centre of pressure kept in
   ``cop_scale`` of it (a margin for the model's rigid flat contact: PyBullet's foot starts to
   rock before the edge) by a cost, ``cop_margin_weight``: a hard margin turns the plan
   infeasible once a push has taken the robot where only the whole sole holds it, and an
   infeasible plan's torques let it fall; the push estimated now held over the
   ``push_lookahead`` [s] after the plan takes effect (it is not known how long it lasts).
   Solved by mim-solvers' CSQP (``qp_iterations`` of ADMM per QP, as many as the optimal
   bound's), ``first_iterations`` from rest when a push starts, then every ``replan_period`` [s]
   ``iterations`` warm-started from the last plan shifted. ``first_plan_delay`` and
   ``plan_delay`` [s] model a planner beside the loop (0: none, the plan is used on the state
   it was computed from): a plan takes effect that much sim time after its state, one plan in
   flight, the paper's command until the first.
3. **The torques**, every step between replans: the plan's torque of the current node plus its
   Riccati feedback on the measured state, ``u = u* - K (x ⊖ x*)``, clamped to the limits.

The paper's controller keeps running underneath (its estimate, its status), its command is
used before the push, after the hand-back and whenever the MPC has no usable plan (a solve that
fails or returns non-finite numbers is counted, its plan dropped).

A replan costs 30-80 ms here, far beyond a 1 kHz step: offline (``run_offline``, the sweep)
and with the simulator in lockstep that only slows the run; the controller node plans inside its
loop too, so in realtime the steps of a replan are answered late (README).
crocoddyl and mim-solvers are needed (``pip install '.[optimal]'``), imported when the first
push is handled.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import pinocchio as pin

from apc_controller.controller_config import ControllerConfig
from apc_controller.trajectory import Trajectory
from msg_tools.errors import ConfigError
from msg_tools.paths import default_urdf

__all__ = ["BalanceCounters", "BalanceMpc", "BalanceMpcConfig", "PushEstimator"]


@dataclass(frozen=True)
class BalanceMpcConfig:
    """How the balance MPC plans.

    Attributes:
        horizon: planned time [s] (> 0, a whole number of ``node_dt``).
        node_dt: time between the plan's nodes [s] (> 0).
        replan_period: time between replans [s] (>= the control step).
        iterations: SQP iterations per replan (>= 1); first_iterations: at a push's start.
        qp_iterations: ADMM iterations of each SQP step's QP (>= 1).
        cop_scale: the fraction of the sole the planned centre of pressure should use (0, 1]:
            a margin for the model's rigid flat contact.
        cop_margin_weight: > 0: the plan may use the margin past ``cop_scale`` at this cost
            weight (the sole's edge stays a constraint; a quadratic barrier on the wrench past
            the margin [N, N·m]); 0: the margin is a constraint.
        push_lookahead: the measured push is assumed to last this much longer [s] (>= 0) than
            the plan takes to take effect (its delay, below).
        engage_force: a measured push above this [N] (> 0) starts the MPC.
        release_time: back to the paper's controller after this long [s] (> 0) with no push
            and every joint within ``release_error`` [rad] (> 0) of the reference.
        state_weight, velocity_weight, control_weight, terminal_weight: cost weights (>= 0;
            velocity relative to state, terminal a multiple of the state weight).
        min_normal_force: smallest planned normal force [N] (>= 0).
        push_link: the link the measured push is attributed to; push_offset [m] in its frame.
        first_plan_delay: the first plan of a push is used this long [s] (>= 0) after the state
            it starts from (the paper's command until then); plan_delay: the same for every
            later plan (>= 0), the plan in use answering meanwhile. A planner beside the loop,
            modelled in sim time (deterministic); 0 and 0: each plan on its own state.
    """

    horizon: float = 0.5
    node_dt: float = 0.01
    replan_period: float = 0.01
    iterations: int = 2
    first_iterations: int = 20
    qp_iterations: int = 1000
    cop_scale: float = 0.9
    cop_margin_weight: float = 30.0
    push_lookahead: float = 0.02
    engage_force: float = 1.5
    release_time: float = 0.5
    release_error: float = 0.02
    state_weight: float = 0.1
    velocity_weight: float = 0.1
    control_weight: float = 1e-3
    terminal_weight: float = 10.0
    min_normal_force: float = 1.0
    push_link: str = "trunk"
    push_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    first_plan_delay: float = 0.0
    plan_delay: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("push_link", "push_offset"):
                continue
            if f.name in ("iterations", "first_iterations", "qp_iterations"):
                if not (isinstance(value, int) and value >= 1):
                    raise ConfigError(f"{f.name}={value!r} must be an integer >= 1")
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ConfigError(f"{f.name}={value!r} must be a finite number")
            low_ok = value >= 0 if f.name in _NON_NEGATIVE else value > 0
            if not low_ok:
                raise ConfigError(
                    f"{f.name}={value!r} must be {'>=' if f.name in _NON_NEGATIVE else '>'} 0"
                )
        if self.cop_scale > 1.0:
            raise ConfigError(f"cop_scale={self.cop_scale} must be <= 1")
        nodes = self.horizon / self.node_dt
        if abs(nodes - round(nodes)) > 1e-9 or round(nodes) < 1:
            raise ConfigError(f"horizon={self.horizon} s must be a whole number (>= 1) of "
                              f"node_dt={self.node_dt} s")  # fmt: skip
        if not (isinstance(self.push_link, str) and self.push_link):
            raise ConfigError(f"push_link={self.push_link!r} must be a link name")
        offset = tuple(float(x) for x in self.push_offset)
        if len(offset) != 3 or not all(math.isfinite(x) for x in offset):
            raise ConfigError(f"push_offset={self.push_offset!r} must be 3 finite numbers [m]")
        object.__setattr__(self, "push_offset", offset)

    @property
    def nodes(self) -> int:
        """Running nodes of the plan."""
        return int(round(self.horizon / self.node_dt))


#: A plan: states (T + 1, nx), torques (T, n) [N·m], Riccati gains (T, n, ndx).
_Plan = tuple[np.ndarray, np.ndarray, np.ndarray]

#: ControllerConfig fields the MPC does not read.
_NOT_USED = frozenset({"mode", "apc_method", "apc_qp_weight", "use_disturbance_estimate",
                       "estimate_cutoff_hz", "estimate_reference", "kp", "kd", "support_margin",
                       "min_normal_force", "zmp_source", "ankle_sensor_joint"})  # fmt: skip
_NON_NEGATIVE = frozenset({"push_lookahead", "state_weight", "velocity_weight", "control_weight",
                           "terminal_weight", "min_normal_force", "first_plan_delay",
                           "plan_delay", "cop_margin_weight"})  # fmt: skip


class PushEstimator:
    """The external force on the robot [N] (world axes) from its momentum balance.

    ``F = m c̈ - f_ground - m g``: ``c`` the whole robot's COM in the world (the foot's measured
    pose and the joints), ``c̈`` from the last three states (unequal spacing allowed), ``f_ground``
    the measured ground force rotated from the sole to the world. Zero until three states.

    Args:
        controller_config: the robot (URDF, joints, foot link).
    """

    def __init__(self, controller_config: ControllerConfig) -> None:
        urdf = controller_config.urdf_path or str(default_urdf())
        self._model = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer())
        self._data = self._model.createData()
        self._foot = self._model.getFrameId(controller_config.foot_link)
        self.mass = float(pin.computeTotalMass(self._model))
        self._weight = self.mass * np.asarray(self._model.gravity.linear, dtype=float)
        self._q = np.zeros(self._model.nq)
        self._c = np.zeros((3, 3))  # the last three COM positions, oldest first
        self._t = np.zeros(3)
        self._seen = 0
        self.force = np.zeros(3)  #: the last estimate (3,) [N], world axes

    def reset(self) -> None:
        self._seen = 0
        self.force[:] = 0.0

    def update(
        self, t: float, foot_position: np.ndarray, foot_orientation: np.ndarray,
        q: np.ndarray, foot_wrench: np.ndarray,
    ) -> np.ndarray:  # fmt: skip
        """Take the state at time ``t`` [s]; returns the force (3,) [N] on the step that led
        to it (a view, updated in place)."""
        x = self._q
        x[:3], x[3:7], x[7:] = foot_position, foot_orientation, q
        model, data = self._model, self._data
        c = pin.centerOfMass(model, data, x, False)
        self._c[:2] = self._c[1:]
        self._c[2] = c
        self._t[:2] = self._t[1:]
        self._t[2] = t
        self._seen += 1
        if self._seen < 3:
            return self.force
        h1, h2 = self._t[1] - self._t[0], self._t[2] - self._t[1]
        if not (h1 > 0.0 and h2 > 0.0):
            return self.force
        acc = 2.0 * ((self._c[2] - self._c[1]) / h2 - (self._c[1] - self._c[0]) / h1) / (h1 + h2)
        pin.updateFramePlacement(model, data, self._foot)
        ground = data.oMf[self._foot].rotation @ np.asarray(foot_wrench[:3], dtype=float)
        np.subtract(self.mass * acc - ground, self._weight, out=self.force)
        return self.force


@dataclass
class BalanceCounters:
    """What the MPC did since the controller was built."""

    engagements: int = 0  #: pushes that started it
    engaged_steps: int = 0  #: steps answered with its torques
    replans: int = 0
    failed_solves: int = 0  #: solves that raised or returned non-finite numbers (plan dropped)
    infeasible_plans: int = 0  #: plans left with a constraint violation or gap above 1e-3
    solve_time_total: float = 0.0  #: [s]
    solve_time_max: float = 0.0  #: [s]
    last_failure: str = field(default="")
    missing_pose: int = 0  #: states given without the foot pose (no push can be measured)


class BalanceMpc:
    """The plan and its torques (module docstring).

    Args:
        controller_config: the robot, its limits and friction (``friction_coefficient``).
        trajectory: the reference the plan returns to.
        config: how it plans.

    Raises:
        MissingDependencyError: crocoddyl or mim-solvers is not installed.
        ConfigError: the robot does not fit the model (see ``LegContactModel``).
    """

    def __init__(
        self,
        controller_config: ControllerConfig,
        trajectory: Trajectory,
        config: BalanceMpcConfig | None = None,
    ) -> None:
        _solvers()  # a missing crocoddyl is an error here, not at the first push
        self.config = config if config is not None else BalanceMpcConfig()
        self.controller_config = controller_config
        self.trajectory = trajectory
        self.estimator = PushEstimator(controller_config)
        self.counters = BalanceCounters()
        self.engaged = False
        self._quiet_since: float | None = None
        self._leg: Any = None  # LegContactModel and the nodes: built at the first push
        self._nodes: list[tuple[Any, Any, Any, Any]] = []
        self._plan: _Plan | None = None
        self._plan_t = 0.0
        #: a plan computed but not yet in effect (``*_plan_delay``): (from [s], plan, its start)
        self._in_flight: tuple[float, _Plan, float] | None = None
        self.last_problem: Any = None  #: the shooting problem of the last replan (inspection)
        self.last_norms = (math.nan, math.nan)  #: its (constraint violation, gap) after solving

    def fits(self, controller_config: ControllerConfig) -> bool:
        """True if ``controller_config`` differs from this MPC's only in what the MPC does not
        use (the projection, its gains and estimate, the mode): a run-time switch of those keeps
        the push being handled and its plan."""
        return all(getattr(controller_config, f.name) == getattr(self.controller_config, f.name)
                   for f in fields(ControllerConfig) if f.name not in _NOT_USED)  # fmt: skip

    @property
    def plan(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray] | None:
        """(its start [s], states (T + 1, nx), torques (T, n) [N·m], gains (T, n, ndx)) of the
        plan in use; None when there is none."""
        return None if self._plan is None else (self._plan_t, *self._plan)

    @property
    def leg(self) -> Any:
        """The :class:`~apc_controller.contact_ocp.LegContactModel` (None before a push)."""
        return self._leg

    def reset(self) -> None:
        """Forget the past: no push handled, no plan, the estimate and counters back to zero."""
        self.estimator.reset()
        self.counters = BalanceCounters()
        self.engaged = False
        self._quiet_since = None
        self._plan = self._in_flight = None

    # -- per step ---------------------------------------------------------------------------

    def step(
        self, t: float, foot_position: np.ndarray, foot_orientation: np.ndarray,
        q: np.ndarray, v: np.ndarray, foot_wrench: np.ndarray,
    ) -> np.ndarray | None:  # fmt: skip
        """The state at ``t`` [s]; returns the torques (n,) [N·m] to apply, or None when the
        paper's controller answers (no push handled, or no usable plan)."""
        cfg = self.config
        force = self.estimator.update(t, foot_position, foot_orientation, q, foot_wrench)
        pushed = float(np.linalg.norm(force)) > cfg.engage_force
        if not self.engaged:
            if not pushed:
                return None
            self.engaged = True
            self.counters.engagements += 1
            self._plan = self._in_flight = None
            self._quiet_since = None
        elif self._released(t, pushed, q):
            self.engaged = False
            self._plan = self._in_flight = None
            return None
        if self._leg is None:
            self._build()
        x = self._leg.state_vector(foot_position, foot_orientation, q, v)
        flight = self._in_flight
        if flight is not None and t >= flight[0] - 1e-9:
            self._in_flight = None
            self._plan, self._plan_t = flight[1], flight[2]
        if self._in_flight is None and (self._plan is None
                                        or t - self._plan_t >= cfg.replan_period - 1e-9):
            self._replan(t, x, force if pushed else None)
        if self._plan is None:
            return None
        xs, us, gains = self._plan
        k = min(int((t - self._plan_t) / cfg.node_dt + 1e-9), len(us) - 1)
        u = us[k] - gains[k] @ self._leg.state.diff(xs[k], x)
        if not math.isfinite(float(u @ u)):
            self._fail(t, "nonfinite_torque")
            return None
        self.counters.engaged_steps += 1
        return np.clip(u, -self._leg.effort, self._leg.effort)

    def _released(self, t: float, pushed: bool, q: np.ndarray) -> bool:
        """The push is over and the joints are back on the reference for ``release_time``."""
        q_r, _, _ = self.trajectory.sample(t)
        if pushed or float(np.max(np.abs(q - q_r))) > self.config.release_error:
            self._quiet_since = None
            return False
        if self._quiet_since is None:
            self._quiet_since = t
        return t - self._quiet_since >= self.config.release_time - 1e-9

    # -- the plan ---------------------------------------------------------------------------

    def _build(self) -> None:
        from apc_controller.contact_ocp import LegContactModel

        cfg, cc = self.config, self.controller_config
        self._leg = leg = LegContactModel(cc, cfg.push_link, cfg.push_offset)
        self._pushed = leg.pushed(np.zeros(3))
        placement = pin.SE3.Identity()  # no position gain on the contact: it is not used
        common = {"node_dt": cfg.node_dt, "friction": cc.friction_coefficient,
                  "min_normal_force": cfg.min_normal_force,
                  "velocity_weight": cfg.velocity_weight,
                  "control_weight": cfg.control_weight, "cop_scale": cfg.cop_scale,
                  "cop_margin_weight": cfg.cop_margin_weight}  # fmt: skip
        x0 = np.zeros(leg.state.nx)
        x0[6] = 1.0
        for k in range(cfg.nodes + 1):
            dt = 0.0 if k == cfg.nodes else cfg.node_dt
            weight = cfg.state_weight * (cfg.terminal_weight if dt == 0.0 else 1.0)
            plain = leg.node(x0, leg.plain, dt, placement, state_weight=weight, **common)
            pushed = leg.node(x0, self._pushed, dt, placement, state_weight=weight, **common)
            self._nodes.append((plain[0], plain[1], pushed[0], pushed[1]))

    def _replan(self, t: float, x: np.ndarray, force: np.ndarray | None) -> None:
        crocoddyl, mim_solvers = _solvers()
        cfg, leg = self.config, self._leg
        if force is not None:
            self._pushed.force[:] = force
        delay = cfg.first_plan_delay if self._plan is None else cfg.plan_delay
        running = []
        for k, (plain, plain_cost, pushed, pushed_cost) in enumerate(self._nodes):
            q_r, v_r, _ = self.trajectory.sample(t + k * cfg.node_dt)
            x_ref = leg.reference_state(x, q_r, v_r)
            plain_cost.reference = x_ref
            pushed_cost.reference = x_ref
            on = force is not None and k * cfg.node_dt < cfg.push_lookahead + delay - 1e-9
            running.append(pushed if on else plain)
        terminal = running.pop()
        problem = crocoddyl.ShootingProblem(x, running, terminal)
        solver = mim_solvers.SolverCSQP(problem)
        solver.max_qp_iters = cfg.qp_iterations
        solver.eps_abs, solver.eps_rel = 1e-4, 0.0
        solver.termination_tolerance = 1e-4
        if self._plan is None:
            xs = [x] * (cfg.nodes + 1)
            us = list(problem.quasiStatic(xs[:-1]))
            iterations = cfg.first_iterations
        else:
            xs_p, us_p, _ = self._plan
            shift = min(int(round((t - self._plan_t) / cfg.node_dt)), cfg.nodes)
            xs = [x, *xs_p[shift + 1:], *([xs_p[-1]] * shift)]
            us = [*us_p[shift:], *([us_p[-1]] * shift)]
            iterations = cfg.iterations
        t0 = time.perf_counter()
        try:
            solver.solve(xs, us, iterations, False)
            plan = (np.array(solver.xs), np.array(solver.us),
                    np.array([np.array(k) for k in solver.K]))  # fmt: skip
        except Exception as exc:  # noqa: BLE001 - a failed solve falls back, counted
            self._plan = None
            self._fail(t, f"exception:{type(exc).__name__}")
            return
        finally:
            elapsed = time.perf_counter() - t0
            c = self.counters
            c.replans += 1
            c.solve_time_total += elapsed
            c.solve_time_max = max(c.solve_time_max, elapsed)
        if not all(np.isfinite(a).all() for a in plan):
            self._plan = None
            self._fail(t, "nonfinite_plan")
            return
        self.last_problem = problem
        self.last_norms = (float(solver.constraint_norm), float(solver.gap_norm))
        if max(self.last_norms) > 1e-3:
            self.counters.infeasible_plans += 1
        if delay > 0.0:
            self._in_flight = (t + delay, plan, t)
        else:
            self._plan, self._plan_t = plan, t

    def _fail(self, t: float, why: str) -> None:
        self.counters.failed_solves += 1
        self.counters.last_failure = f"{why} at t={t:.3f} s"


def _solvers() -> tuple[Any, Any]:
    from apc_controller.contact_ocp import solvers

    return solvers()
