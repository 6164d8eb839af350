"""The APC controller: inverse dynamics + PD (Eq. 4) with the ZMP-plane projection (Fig. 4-5).

``ApcController(config).step(state) -> Command``, once per control period:

1. reference ``(q_r, v_r, a_r)`` at ``state.time``;
2. ``a_desired = a_r - K_D (q̇ - v_r) - K_P (q - q_r)`` (Eq. 4, e = q - q_r);
3. mode ``apc``: if the model ZMP of ``a_desired`` (Eq. 13) is outside the (shrunk) support
   polygon, project ``a_desired`` onto the ZMP-plane(s) of the nearest violated edge(s)
   (Eq. 14-21) -> ``a_applied``; mode ``id`` and inside: ``a_applied = a_desired``;
4. ``tau = D a_applied + h + G``, clamped to the effort limits (reported in ``saturated``);
5. ``zmp_model`` = model ZMP of the acceleration the clamped torques really produce.

Both modes run the same code; with the projection inactive they give bit-identical torques.

``apc.method`` (:mod:`apc_controller.projection`): ``orthogonal`` (the paper), ``scaled``
(``a_applied = s a_desired``, the largest s in [0, 1] whose model ZMP is in the polygon, every
edge considered), ``inertia_weighted`` (the projection in the metric D(q)), ``qp``
(:mod:`apc_controller.zmp_qp`: polygon, torque limits, minimum normal force and friction
pyramid in one QP). The switching of the paper is kept for all of them: the QP runs only on
steps where ``a_desired`` violates one of its constraints (model ZMP outside the polygon, a
torque over its limit, normal force below the minimum, friction outside the pyramid); on the
other steps the command is plain inverse dynamics, bit-identical to mode ``id``. A method that
cannot produce its answer (no scale in range, QP infeasible or failed) falls back to the
orthogonal projection (then clamping), with status ``projected:<method>:<why>``, counted in
``counters.method_fallbacks``.

``balance = 'mpc'`` (:mod:`apc_controller.balance_mpc`): a push measured from the robot's
momentum hands the torques to a receding-horizon plan of the whole leg (status
``balance:mpc``, ``zmp_model`` the model ZMP of its torques) until the robot is back on its
reference; every step before and after, and any step without a usable plan, is the command
above. Its counts are in :attr:`ApcController.balance` (``counters``).

``apc.use_disturbance_estimate`` (:mod:`apc_controller.disturbance`): the foot-wrench prediction
error of the last step, low-passed, is added to the ground reaction ``b`` before the ZMP map,
the planes and the QP are formed. Off, nothing of it runs.

Nothing in :meth:`ApcController.step` raises: non-finite inputs or numerical failures give a
safe command (``tau = G(q) - D K_D q̇`` clamped, or zeros without a finite state) with status
``fallback:<why>``, and are counted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from apc_controller.controller_config import ControllerConfig
from apc_controller.disturbance import DisturbanceEstimator
from apc_controller.model import LegModel
from apc_controller.polygon import SupportPolygon
from apc_controller.projection import project, project_onto_planes, project_scaled
from apc_controller.trajectory import (
    Trajectory,
)
from apc_controller.zmp import ZmpMap, ground_wrench_from_ankle_sensor
from apc_controller.zmp_qp import ZmpQp, ZmpQpSolver
from msg_tools.errors import ConfigError, FrameNotFoundError
from msg_tools.geometry import zmp_from_wrench

if TYPE_CHECKING:
    from apc_controller.balance_mpc import BalanceMpcConfig

__all__ = [
    "ApcController",
    "Command",
    "ControllerCounters",
    "RobotState",
]

@dataclass(frozen=True)
class RobotState:
    """What the controller reads each step.

    Attributes:
        time: sim time [s].
        q: joint positions (n,) [rad], ``joints`` order.
        v: joint velocities (n,) [rad/s].
        foot_wrench: ground reaction on the foot (6,) [N, N·m] at the sole origin, sole axes.
        ankle_wrench: ankle F/T sensor reading (6,) [N, N·m] (the foot on the leg, at the sensor
            joint, in its child frame's axes); only needed with ``zmp_source='ankle_sensor'``.
        foot_position: the sole frame's origin (3,) [m] in the world, and foot_orientation its
            orientation (4,) (quaternion x, y, z, w); only needed with ``balance='mpc'``.
    """

    time: float
    q: np.ndarray
    v: np.ndarray
    foot_wrench: np.ndarray
    ankle_wrench: np.ndarray | None = None
    foot_position: np.ndarray | None = None
    foot_orientation: np.ndarray | None = None


@dataclass(frozen=True)
class Command:
    """What the controller answers (arrays (n,) unless noted; NaN where not computed).

    Attributes:
        time: the state's time [s].
        tau: joint torques to apply [N·m], within the effort limits, always finite.
        q_ref, v_ref, a_ref: reference [rad, rad/s, rad/s²].
        a_desired: PD acceleration of Eq. 4 [rad/s²].
        a_applied: after the projection (= a_desired when inactive) [rad/s²], before clamping.
        zmp_measured: (2,) [m] sole frame, from the configured source.
        zmp_model: (2,) [m], model ZMP of the acceleration the clamped ``tau`` produces.
        projection_active: the projection changed the acceleration on this step.
        violated_edges: polygon edges projected onto (indices into the shrunk polygon).
        saturated: (n,) bool, the joint's torque was clamped.
        status: ``ok``, ``projected``, ``projected:degenerate``, ``projected:<method>:<why>``
            (the method fell back to the orthogonal projection), ``low_normal_force`` or
            ``fallback:<why>``.
        disturbance_estimate: (6,) [N, N·m] the d̂ added to the ground reaction on this step,
            sole frame; ``None`` with the estimate off.
    """

    time: float
    tau: np.ndarray
    q_ref: np.ndarray
    v_ref: np.ndarray
    a_ref: np.ndarray
    a_desired: np.ndarray
    a_applied: np.ndarray
    zmp_measured: np.ndarray
    zmp_model: np.ndarray
    projection_active: bool
    violated_edges: tuple[int, ...]
    saturated: np.ndarray
    status: str
    disturbance_estimate: np.ndarray | None = None


_new_object = object.__new__


def _command(
    time: float,
    tau: np.ndarray,
    q_ref: np.ndarray,
    v_ref: np.ndarray,
    a_ref: np.ndarray,
    a_desired: np.ndarray,
    a_applied: np.ndarray,
    zmp_measured: np.ndarray,
    zmp_model: np.ndarray,
    projection_active: bool,
    violated_edges: tuple[int, ...],
    saturated: np.ndarray,
    status: str,
    disturbance_estimate: np.ndarray | None,
) -> Command:
    """``Command(...)`` for the 1 kHz step, equal to it field for field, and as frozen.

    The dataclass ``__init__`` of a frozen class sets each of the 14 fields through
    ``object.__setattr__`` (1.7 µs, 3.1 µs called with keywords: a tenth of the step); this fills
    the new instance's ``__dict__`` directly (0.4 µs). ``Command`` has no ``__post_init__``;
    ``test_controller`` checks that this gives the fields of the dataclass, in order.
    """
    cmd = _new_object(Command)
    d = cmd.__dict__
    d["time"] = time
    d["tau"] = tau
    d["q_ref"] = q_ref
    d["v_ref"] = v_ref
    d["a_ref"] = a_ref
    d["a_desired"] = a_desired
    d["a_applied"] = a_applied
    d["zmp_measured"] = zmp_measured
    d["zmp_model"] = zmp_model
    d["projection_active"] = projection_active
    d["violated_edges"] = violated_edges
    d["saturated"] = saturated
    d["status"] = status
    d["disturbance_estimate"] = disturbance_estimate
    return cmd


@dataclass
class ControllerCounters:
    """Step counts since the last reset."""

    steps: int = 0
    activations: int = 0  #: steps with the projection active
    saturations: int = 0  #: steps with at least one torque clamped
    fallbacks: int = 0  #: steps answered with the safe command
    low_normal_force: int = 0  #: steps where the model normal force was below the minimum
    last_fallback: str = field(default="")  #: reason of the last fallback
    method_fallbacks: int = 0  #: active steps where the method fell back to orthogonal
    last_method_fallback: str = field(default="")  #: ``<method>:<why>`` of the last one
    degenerate_projections: int = 0  #: active steps with dependent or vanishing plane normals


# -- the controller ----------------------------------------------------------------------------

_UNSET: Any = object()  # "the measured wrench was not computed yet"


def _as_wrench(value: Any) -> np.ndarray | None:
    """A finite float wrench (6,), or ``None``."""
    if value is None:
        return None
    try:
        w = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None
    if w.shape != (6,) or not math.isfinite(float(w @ w)):
        return None
    return w


class ApcController:
    """Inverse dynamics + PD with the acceleration projection on the ZMP-plane.

    Args:
        config: settings.
        model: a LegModel to use (its joint order must be ``config.joints``); built from the
            configuration if ``None``.
        balance_config: how the balance MPC plans (``balance='mpc'``;
            :class:`~apc_controller.balance_mpc.BalanceMpcConfig`, its defaults if ``None``).

    Raises:
        ConfigError: the model does not match the configuration.
        MissingDependencyError: ``balance='mpc'`` without crocoddyl and mim-solvers.
    """

    def __init__(
        self,
        config: ControllerConfig | None = None,
        model: LegModel | None = None,
        balance_config: BalanceMpcConfig | None = None,
    ) -> None:
        config = config if config is not None else ControllerConfig()
        self._balance_config = balance_config
        self._model = model if model is not None else config.make_model()
        if self._model.joint_names != config.joints:
            raise ConfigError(
                f"model joints {list(self._model.joint_names)} must equal config joints "
                f"{list(config.joints)}"
            )
        if config.ankle_sensor_joint not in self._model.joint_names:
            raise FrameNotFoundError(config.ankle_sensor_joint, self._model.joint_names)
        self._n = self._model.nv
        self._zmap = ZmpMap(*self._zero_affine(), min_normal_force=config.min_normal_force)
        self._nan2 = np.full(2, np.nan)
        self.counters = ControllerCounters()
        self._estimator: DisturbanceEstimator | None = None
        self._b_used = np.zeros(6)  # b + d̂ (estimate on)
        self._balance: Any = None
        self._apply_config(config)

    def _zero_affine(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros((6, self._n)), np.zeros(6)

    def _apply_config(self, config: ControllerConfig) -> None:
        self._config = config
        self._kp = np.array(config.kp)
        self._kd = np.array(config.kd)
        self._limits = np.array(config.effort_limits)
        self._neg_limits = -self._limits
        self._polygon = config.polygon()
        normals, offsets = self._polygon.edges
        self._edges = [(normals[i], float(offsets[i])) for i in range(len(self._polygon))]
        # edge i's plane from the (fz, mx, my) rows of the ground reaction: [-o_i, a_y, -a_x]
        self._edge_selection = np.column_stack((-offsets, normals[:, 1], -normals[:, 0]))
        self._trajectory = config.make_trajectory()
        self._apc = config.mode == "apc"
        self._method = config.apc_method
        self._min_fz = config.min_normal_force
        self._zmap.min_normal_force = config.min_normal_force
        self._ankle = config.zmp_source == "ankle_sensor"
        self._mu = config.friction_coefficient
        if config.apc_method == "qp":
            self._qp: ZmpQp | None = ZmpQp(
                normals,
                offsets,
                self._limits,
                config.min_normal_force,
                config.friction_coefficient,
                config.apc_qp_weight,
                config.joints,
            )
            self._qp_solver: ZmpQpSolver | None = ZmpQpSolver(self._qp)
        else:
            self._qp = self._qp_solver = None
        if config.balance == "none":
            self._balance = None
        elif self._balance is None or not self._balance.fits(config):
            from apc_controller.balance_mpc import BalanceMpc

            self._balance = BalanceMpc(config, self._trajectory, self._balance_config)
        old = self._estimator
        if not config.use_disturbance_estimate:
            self._estimator = None
        elif (
            old is not None
            and old.reference == config.estimate_reference
            and old.min_normal_force == config.min_normal_force
        ):
            old.set_cutoff(config.estimate_cutoff_hz)  # keeps the estimate
        else:
            self._estimator = DisturbanceEstimator(
                self._n,
                config.estimate_cutoff_hz,
                config.estimate_reference,
                config.min_normal_force,
            )

    # -- public API ---------------------------------------------------------------------------

    @property
    def config(self) -> ControllerConfig:
        return self._config

    @property
    def model(self) -> LegModel:
        return self._model

    @property
    def polygon(self) -> SupportPolygon:
        """The support polygon in use (shrunk by the margin)."""
        return self._polygon

    @property
    def trajectory(self) -> Trajectory:
        return self._trajectory

    @property
    def mode(self) -> str:
        return self._config.mode

    def set_mode(self, mode: str) -> None:
        """Switch between ``apc`` and ``id`` at run time.

        Raises:
            ConfigError: unknown mode.
        """
        self.reconfigure(replace(self._config, mode=mode))

    def reconfigure(self, config: ControllerConfig) -> None:
        """Use new settings (same joints and robot); counters are kept.

        Raises:
            ConfigError: the joints, URDF or foot link differ (build a new controller).
        """
        old = self._config
        for name in ("joints", "urdf_path", "foot_link"):
            if getattr(config, name) != getattr(old, name):
                raise ConfigError(
                    f"{name} cannot change at run time ({getattr(old, name)!r} -> "
                    f"{getattr(config, name)!r})"
                )
        self._apply_config(config)

    @property
    def disturbance_estimator(self) -> DisturbanceEstimator | None:
        """The estimator (``None`` with ``use_disturbance_estimate`` off)."""
        return self._estimator

    @property
    def balance(self) -> Any:
        """The balance MPC (:class:`~apc_controller.balance_mpc.BalanceMpc`; ``None`` with
        ``balance='none'``)."""
        return self._balance

    @property
    def qp(self) -> ZmpQp | None:
        """The QP of the last ``qp`` step, as built (``None`` for the other methods)."""
        return self._qp

    @property
    def qp_solver(self) -> ZmpQpSolver | None:
        return self._qp_solver

    def reset(self) -> None:
        """Forget the past: counters back to zero, disturbance estimate to zero, QP warm start
        dropped."""
        self.counters = ControllerCounters()
        if self._estimator is not None:
            self._estimator.reset()
        if self._qp_solver is not None:
            self._qp_solver.reset()
        if self._balance is not None:
            self._balance.reset()

    def step(self, state: RobotState) -> Command:
        """One control step; never raises (see the module docstring)."""
        counters = self.counters
        counters.steps += 1
        try:
            cmd = self._step(state)
            if self._balance is not None and not cmd.status.startswith("fallback"):
                cmd = self._balance_step(state, cmd)
            return cmd
        except Exception as exc:  # numerical trouble in the loop: safe command, counted
            return self._fallback(state, f"exception:{type(exc).__name__}")

    def _balance_step(self, state: RobotState, cmd: Command) -> Command:
        """The balance MPC's torques instead of ``cmd``'s when it has a plan (``cmd`` else)."""
        if state.foot_position is None or state.foot_orientation is None:
            self._balance.counters.missing_pose += 1  # it cannot measure a push without it
            return cmd
        tau = self._balance.step(state.time, state.foot_position, state.foot_orientation,
                                 np.asarray(state.q, dtype=float),
                                 np.asarray(state.v, dtype=float),
                                 np.asarray(state.foot_wrench, dtype=float))  # fmt: skip
        if tau is None:
            return cmd
        saturated = np.abs(tau) >= self._limits
        zmp = self._zmap.zmp(self._model.qdd_from_tau(tau))  # model and map are this step's
        return replace(cmd, tau=tau, saturated=saturated, status="balance:mpc",
                       zmp_model=self._nan2.copy() if zmp is None else zmp,
                       projection_active=False, violated_edges=())  # fmt: skip

    # -- internals ----------------------------------------------------------------------------

    def _step(self, state: RobotState) -> Command:
        n = self._n
        t = float(state.time)
        q = np.asarray(state.q, dtype=float)
        v = np.asarray(state.v, dtype=float)
        if q.shape != (n,) or v.shape != (n,):
            return self._fallback(state, "bad_shape")
        # A sum is NaN or inf if an entry is (inf - inf is NaN); a Python sum of the list costs a
        # third of q @ q.
        if not (math.isfinite(t) and math.isfinite(sum(q.tolist()) + sum(v.tolist()))):
            return self._fallback(state, "nonfinite_state")

        q_r, v_r, a_r = self._trajectory.sample(t)
        model = self._model
        model.update(q, v)
        zmap = self._zmap
        A, b = model.ground_reaction_affine()
        estimator = self._estimator
        if estimator is None:
            source = _UNSET
            d_hat = None
            b_used = b
            zmap.update(A, b)
        else:
            source = self._source_wrench(state)
            d_hat = estimator.update(t, v, _as_wrench(source))
            b_used = self._b_used
            np.add(b, d_hat, out=b_used)
            zmap.update(A, b_used)

        a_des = a_r - self._kd * (v - v_r) - self._kp * (q - q_r)  # Eq. 4
        a = a_des
        active = False
        edges: tuple[int, ...] = ()
        status = "ok"
        zmp_des = zmap.zmp(a_des)
        if zmp_des is None:
            status = "low_normal_force"
            self.counters.low_normal_force += 1
        tau = None
        if not self._apc:
            pass
        elif self._qp is not None:
            a, active, edges, status, tau = self._qp_step(a_des, zmp_des, A, b_used, status)
        elif zmp_des is not None and not self._polygon.contains(zmp_des):
            edges = self._polygon.nearest_violated_edges(zmp_des)
            if self._method == "scaled":
                W_all, w0_all = self._all_edge_planes(A, b_used)
                rows = list(edges)
                result = project_scaled(a_des, W_all, w0_all, fallback=(W_all[rows], w0_all[rows]))
                if not result.fallback:  # the edge the scaled ZMP stops on
                    edges = (int(np.argmax(W_all @ result.qdd + w0_all)),)
            else:
                planes = [zmap.edge_plane(*self._edges[i]) for i in edges]
                W = np.array([plane[0] for plane in planes])
                w0 = np.array([plane[1] for plane in planes])
                result = project(self._method, a_des, W, w0, D=model.D)
            a = result.qdd
            active = True
            if result.fallback:
                status = f"projected:{result.fallback}"
                self._count_method_fallback(result.fallback)
            else:
                status = "projected:degenerate" if result.degenerate else "projected"
                if result.degenerate:
                    self.counters.degenerate_projections += 1
            self.counters.activations += 1

        if tau is None:
            tau = model.tau(a)
        if not math.isfinite(sum(tau.tolist())):
            return self._fallback(state, "nonfinite_torque")
        saturated = np.abs(tau) > self._limits
        if True in saturated.tolist():  # a fifth of np.count_nonzero on 5 entries
            np.minimum(tau, self._limits, out=tau)
            np.maximum(tau, self._neg_limits, out=tau)
            a_real = model.qdd_from_tau(tau)
            self.counters.saturations += 1
            zmp_model = zmap.zmp(a_real)
        else:
            a_real = a
            # a_des unchanged: its ZMP, computed above by the same map, is the model ZMP
            zmp_model = zmp_des if a is a_des else zmap.zmp(a)
        if estimator is not None:
            estimator.remember(t, v, A, b, a_real)

        return _command(
            t,
            tau,
            q_r,
            v_r,
            a_r,
            a_des,
            a,
            self._measured_zmp(state, source),
            self._nan2.copy() if zmp_model is None else zmp_model,
            active,
            edges,
            saturated,
            status,
            None if d_hat is None else d_hat.copy(),
        )

    def _count_method_fallback(self, why: str) -> None:
        self.counters.method_fallbacks += 1
        self.counters.last_method_fallback = why

    def _all_edge_planes(self, A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ZMP-planes of every polygon edge, W (k, n) and w0 (k,), positive outside: row i is
        :meth:`ZmpMap.edge_plane` of edge i, ``fz (a_i·p - o_i)`` from the (fz, mx, my) rows."""
        P = self._edge_selection
        return P @ A[2:5], P @ b[2:5]

    def _qp_step(
        self,
        a_des: np.ndarray,
        zmp_des: np.ndarray | None,
        A: np.ndarray,
        b: np.ndarray,
        status: str,
    ) -> tuple[np.ndarray, bool, tuple[int, ...], str, np.ndarray | None]:
        """The ``qp`` method: (a_applied, active, edges, status, tau or None).

        The QP runs only if ``a_des`` violates one of its constraints (the paper's switching);
        otherwise ``a_des`` is returned unchanged with its torques (``D a_des + h + G``, the
        same operation as in mode ``id``).
        """
        model, qp, solver = self._model, self._qp, self._qp_solver
        assert qp is not None and solver is not None
        outside = zmp_des is None or not self._polygon.contains(zmp_des)
        if not outside:
            fx, fy, fz = (A[:3] @ a_des).tolist()
            limit = self._mu * (fz + float(b[2]))
            fx += float(b[0])
            fy += float(b[1])
            if -limit <= fx <= limit and -limit <= fy <= limit:
                tau = model.tau(a_des)
                if not (np.abs(tau) > self._limits).any():
                    return a_des, False, (), status, tau
        qp.build(a_des, model.D, model.nle, A, b)
        result = solver.solve()
        self.counters.activations += 1
        if result.solved:
            edges = tuple(int(i) for i in np.flatnonzero(result.active[qp.edges]))
            return result.qdd, True, edges, "projected", None
        why = f"qp:{result.status}"
        self._count_method_fallback(why)
        if zmp_des is None or not outside:
            return a_des, True, (), f"projected:{why}", None  # nothing to project: clamping
        edges = self._polygon.nearest_violated_edges(zmp_des)
        planes = [self._zmap.edge_plane(*self._edges[i]) for i in edges]
        W = np.array([p[0] for p in planes])
        w0 = np.array([p[1] for p in planes])
        return project_onto_planes(a_des, W, w0).qdd, True, edges, f"projected:{why}", None

    def _source_wrench(self, state: RobotState) -> Any:
        """The ground reaction from the configured source, as given (``None`` if missing)."""
        if not self._ankle:
            return state.foot_wrench
        if state.ankle_wrench is None:
            return None
        model = self._model
        R, pos = model.joint_frame(self._config.ankle_sensor_joint)
        return ground_wrench_from_ankle_sensor(
            np.asarray(state.ankle_wrench, dtype=float),
            0.0,
            model.foot_mass,
            model.foot_com,
            model.gravity,
            sensor_rotation=R,
            sensor_position=pos,
        )

    def _measured_zmp(self, state: RobotState, source: Any = _UNSET) -> np.ndarray:
        """Measured ZMP (2,) [m], NaN if there is none (no contact, missing or bad data).

        ``source``: the wrench :meth:`_source_wrench` gave for this state, if already known.
        """
        wrench = self._source_wrench(state) if source is _UNSET else source
        if wrench is None:
            return self._nan2.copy()
        try:
            zmp = zmp_from_wrench(wrench, self._min_fz)
        except (TypeError, ValueError, IndexError):
            zmp = None
        return self._nan2.copy() if zmp is None else zmp

    def _safe_torque(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Gravity compensation plus joint damping, clamped; zeros without a finite q."""
        n = self._n
        zero = np.zeros(n)
        if q.shape != (n,) or not np.all(np.isfinite(q)):
            return zero
        try:
            if v.shape == (n,) and np.all(np.isfinite(v)):
                tau = self._model.rnea(q, zero, -self._kd * v)  # D(-K_D v) + G
            else:
                tau = self._model.gravity_torque(q)
        except Exception:
            return zero
        if not np.all(np.isfinite(tau)):
            return zero
        return np.clip(tau, self._neg_limits, self._limits)

    def _fallback(self, state: RobotState, why: str) -> Command:
        counters = self.counters
        counters.fallbacks += 1
        counters.last_fallback = why
        if self._estimator is not None:
            self._estimator.forget()  # the safe torque is not what the model predicted
        n = self._n
        nan = np.full(n, np.nan)
        try:
            q = np.asarray(state.q, dtype=float).reshape(-1)
            v = np.asarray(state.v, dtype=float).reshape(-1)
        except Exception:
            q = v = nan
        tau = self._safe_torque(q, v)
        try:
            t = float(state.time)
        except Exception:
            t = math.nan
        q_r = v_r = a_r = nan
        if math.isfinite(t):
            try:
                q_r, v_r, a_r = self._trajectory.sample(t)
            except Exception:
                pass
        try:
            zmp_measured = self._measured_zmp(state)
        except Exception:
            zmp_measured = self._nan2.copy()
        return Command(
            time=t,
            tau=tau,
            q_ref=np.array(q_r, dtype=float),
            v_ref=np.array(v_r, dtype=float),
            a_ref=np.array(a_r, dtype=float),
            a_desired=nan.copy(),
            a_applied=nan.copy(),
            zmp_measured=zmp_measured,
            zmp_model=self._nan2.copy(),
            projection_active=False,
            violated_edges=(),
            saturated=np.zeros(n, dtype=bool),
            status=f"fallback:{why}",
        )
