"""The leg standing on its sole as crocoddyl models it: one home for the optimal control model
shared by the optimal push bound (:mod:`apc_controller.optimal_bound`) and the balance MPC
(:mod:`apc_controller.balance_mpc`).

* the whole robot (Pinocchio, free-flyer at the foot, the URDF's joints) with a 6-D contact at
  the sole (crocoddyl's contact dynamics: the ground wrench is the contact's Lagrange
  multiplier), an extra frame at the sole rectangle's centre and, for a push with an offset,
  one at the push point;
* a push as a generalised force ``J_p(q)ᵀ F`` of a world force ``F`` at that frame
  (:meth:`LegContactModel.pushed`), its derivative by forward differences on the manifold;
* one node (:meth:`LegContactModel.node`): a quadratic cost on the joints' distance to a
  reference state and on the torques; constraints: the joints within their URDF position and
  velocity limits, and on running nodes the torques within the effort limits and the ground
  wrench in the sole's wrench cone (normal force ``>= min_normal_force``, the centre of
  pressure inside the sole rectangle, the friction pyramid ``μ``); a margin inside the sole
  (``cop_scale``) either as part of that constraint or, with ``cop_margin_weight``, as a
  quadratic-barrier cost on the wrench past it (soft: a plan may use the margin when nothing
  else keeps the robot up, instead of becoming infeasible); a terminal node may also box the
  joints around the reference.

crocoddyl and mim-solvers are imported only when a model is built (``pip install
'.[optimal]'``); the wheels of crocoddyl 3.2.1 are built against Pinocchio 4.0.0 and crash with
4.1.0 (see setup.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from apc_controller.controller_config import ControllerConfig
from msg_tools.errors import ConfigError, MissingDependencyError
from msg_tools.paths import default_urdf

__all__ = ["LegContactModel", "sole_rectangle", "solvers"]

#: A bound no state or wrench reaches (the free-flyer's, and the cone's upper normal force).
_BIG = 1e9


def solvers() -> tuple[Any, Any]:
    """(crocoddyl, mim_solvers), or a MissingDependencyError that says what to install."""
    try:
        import crocoddyl
        import mim_solvers
    except ImportError as exc:
        raise MissingDependencyError(
            f"the optimal push bound and the balance MPC need crocoddyl and mim-solvers ({exc}); "
            "install them with pip install '.[optimal]'"
        ) from exc
    return crocoddyl, mim_solvers


def sole_rectangle(config: ControllerConfig) -> tuple[np.ndarray, np.ndarray]:
    """(centre (2,), size (2,)) [m] of the support polygon, which must be an axis-aligned
    rectangle in the sole frame (the wrench cone is one); ConfigError otherwise."""
    pts = np.asarray(config.support_polygon, dtype=float).reshape(-1, 2)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    on_corner = np.all(np.isclose(pts, lo) | np.isclose(pts, hi), axis=1)
    if len(pts) != 4 or not on_corner.all():
        raise ConfigError(
            f"support_polygon={list(config.support_polygon)} must be an axis-aligned rectangle "
            "for the optimal bound and the balance MPC"
        )
    return (lo + hi) / 2.0, hi - lo


class LegContactModel:
    """The leg of ``controller_config`` on its sole, for crocoddyl.

    Args:
        controller_config: the robot (URDF, joints, sole polygon, effort limits).
        push_link, push_offset: where pushes act (offset in the link frame [m]).

    Attributes:
        model: the Pinocchio model (free-flyer at the foot, the two extra frames).
        state: crocoddyl's ``StateMultibody`` of it; x = (foot position, foot quaternion xyzw,
            joints, foot twist, joint velocities).
        sole: frame id of the sole rectangle's centre; push_frame: of the push point.
        sole_centre: (3,) [m] that centre in the sole frame.
        size: (2,) [m] the sole rectangle.
        effort: (n,) [N·m] the torque limits: the smaller of ``controller_config``'s and the
            URDF's.

    Raises:
        ConfigError: the URDF's joints are not the controller's, a missing foot or push link,
            a support polygon that is not an axis-aligned rectangle.
    """

    def __init__(
        self,
        controller_config: ControllerConfig,
        push_link: str = "trunk",
        push_offset: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> None:
        crocoddyl, _ = solvers()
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
        model.addFrame(pin.Frame("contact_ocp_sole", foot.parentJoint, foot_id,
                                 foot.placement * pin.SE3(np.eye(3), np.array([*centre, 0.0])),
                                 pin.OP_FRAME))  # fmt: skip
        if not model.existFrame(push_link):
            raise ConfigError(f"push_link={push_link!r} is not a frame of the URDF")
        link = model.getFrameId(push_link)
        offset = np.asarray(push_offset, dtype=float)
        if np.any(offset != 0.0):
            model.addFrame(pin.Frame("contact_ocp_push", model.frames[link].parentJoint, link,
                                     model.frames[link].placement * pin.SE3(np.eye(3), offset),
                                     pin.OP_FRAME))  # fmt: skip
            link = model.getFrameId("contact_ocp_push")
        self.model = model
        self.nu = model.nv - 6
        self.state = crocoddyl.StateMultibody(model)  # after the frames: it holds a copy
        self.sole = model.getFrameId("contact_ocp_sole")
        self.push_frame = link
        self.sole_centre = np.array([centre[0], centre[1], 0.0])
        self.size = size
        self.effort = np.minimum(np.asarray(controller_config.effort_limits, dtype=float),
                                 model.effortLimit[6:])  # fmt: skip
        self.plain = crocoddyl.ActuationModelFloatingBase(self.state)
        self._limits = (
            np.concatenate([np.full(6, -_BIG), model.lowerPositionLimit[7:], np.full(6, -_BIG),
                            -model.velocityLimit[6:]]),
            np.concatenate([np.full(6, _BIG), model.upperPositionLimit[7:], np.full(6, _BIG),
                            model.velocityLimit[6:]]),
        )  # fmt: skip

    def state_vector(
        self, foot_position: Sequence[float], foot_orientation: Sequence[float],
        q: Sequence[float], v: Sequence[float],
    ) -> np.ndarray:  # fmt: skip
        """x of a measured state: the foot's pose (quaternion xyzw), joints and joint
        velocities [m, rad, rad/s]; the foot's twist is taken as zero (the simulator does not
        observe it, and the contact holds the foot)."""
        return np.concatenate([foot_position, foot_orientation, q, np.zeros(6), v])

    def reference_state(self, x0: np.ndarray, q_ref: np.ndarray, v_ref: np.ndarray) -> np.ndarray:
        """The reference x: the foot where ``x0`` has it, at rest, the joints at (q_ref, v_ref)."""
        return np.concatenate([x0[:7], q_ref, np.zeros(6), v_ref])

    def sole_placement(self, x: np.ndarray) -> Any:
        """The sole frame's placement (``pin.SE3``) in state ``x``."""
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, x[: self.model.nq])
        return data.oMf[self.sole].copy()

    def pushed(self, force: Sequence[float]) -> Any:
        """The actuation with a world force ``force`` (3,) [N] at the push frame; its
        ``force`` array may be changed in place between solves."""
        return _pushed_actuation(self.state, self.push_frame, np.array(force, dtype=float))

    def node(
        self,
        x_ref: np.ndarray,
        actuation: Any,
        dt: float,
        sole_placement: Any,
        *,
        node_dt: float,
        friction: float,
        min_normal_force: float,
        state_weight: float,
        velocity_weight: float,
        control_weight: float,
        cop_scale: float = 1.0,
        cop_margin_weight: float = 0.0,
        end_tolerance: tuple[float, float] | None = None,
    ) -> tuple[Any, Any]:
        """One node: ``dt`` > 0 a running node, 0 the terminal one.

        Args:
            x_ref: the reference state of the cost.
            actuation: :attr:`plain` or :meth:`pushed`.
            dt: the node's duration [s] (Euler step).
            node_dt: the problem's node spacing [s]: the contact's velocity stabilisation
                (Baumgarte gain 1 / node_dt), the same on the terminal node.
            sole_placement: the contact's reference placement (:meth:`sole_placement`).
            friction: μ of the friction pyramid [-].
            min_normal_force: [N].
            state_weight, velocity_weight, control_weight: cost weights (velocity relative to
                state).
            cop_scale: the centre of pressure may use this fraction of the sole (0, 1].
            cop_margin_weight: 0: ``cop_scale`` is a constraint; > 0: the constraint is the
                whole sole and the wrench past ``cop_scale`` of it is a quadratic-barrier cost
                of this weight [1 / (N·m)²].
            end_tolerance: (|q - q_ref|, |v - v_ref|) [rad, rad/s] boxed on a terminal node.

        Returns:
            (crocoddyl's ``IntegratedActionModelEuler``, the state cost's residual, whose
            ``reference`` may be changed between solves).
        """
        crocoddyl, _ = solvers()
        state, nu = self.state, self.nu
        terminal = dt == 0.0
        contacts = crocoddyl.ContactModelMultiple(state, nu)
        contacts.addContact("sole", crocoddyl.ContactModel6D(
            state, self.sole, sole_placement, pin.LOCAL, nu,
            np.array([0.0, 1.0 / node_dt])))  # fmt: skip
        costs = crocoddyl.CostModelSum(state, nu)
        weights = np.concatenate([np.zeros(6), np.ones(nu), np.zeros(6),
                                  velocity_weight * np.ones(nu)])  # fmt: skip
        residual = crocoddyl.ResidualModelState(state, x_ref, nu)
        costs.addCost("state", crocoddyl.CostModelResidual(
            state, crocoddyl.ActivationModelWeightedQuad(weights), residual), state_weight)
        costs.addCost("torque", crocoddyl.CostModelResidual(
            state, crocoddyl.ResidualModelControl(state, nu)), control_weight)
        constraints = crocoddyl.ConstraintModelManager(state, nu)
        constraints.addConstraint("limits", crocoddyl.ConstraintModelResidual(
            state, crocoddyl.ResidualModelState(state, nu), *self._limits))  # fmt: skip
        if terminal and end_tolerance is not None:
            tol = np.concatenate([np.full(6, _BIG), np.full(nu, end_tolerance[0]),
                                  np.full(6, _BIG), np.full(nu, end_tolerance[1])])  # fmt: skip
            constraints.addConstraint("end", crocoddyl.ConstraintModelResidual(
                state, crocoddyl.ResidualModelState(state, x_ref, nu), -tol, tol))
        elif not terminal:
            soft = cop_margin_weight > 0.0
            hard = self._cone(friction, 1.0 if soft else cop_scale, min_normal_force)
            constraints.addConstraint("cone", crocoddyl.ConstraintModelResidual(
                state, crocoddyl.ResidualModelContactWrenchCone(state, self.sole, hard, nu),
                hard.lb, hard.ub))  # fmt: skip
            if soft:
                margin = self._cone(friction, cop_scale, min_normal_force)
                barrier = crocoddyl.ActivationModelQuadraticBarrier(
                    crocoddyl.ActivationBounds(margin.lb, margin.ub))
                costs.addCost("cop_margin", crocoddyl.CostModelResidual(
                    state, barrier,
                    crocoddyl.ResidualModelContactWrenchCone(state, self.sole, margin, nu)),
                    cop_margin_weight)  # fmt: skip
            constraints.addConstraint("torque", crocoddyl.ConstraintModelResidual(
                state, crocoddyl.ResidualModelControl(state, nu), -self.effort, self.effort))
        dam = crocoddyl.DifferentialActionModelContactFwdDynamics(
            state, actuation, contacts, costs, constraints, 0.0, True)
        return crocoddyl.IntegratedActionModelEuler(dam, dt), residual

    def _cone(self, friction: float, cop_scale: float, min_normal_force: float) -> Any:
        """The sole's wrench cone (friction pyramid, the centre of pressure inside
        ``cop_scale`` of the rectangle, normal force >= ``min_normal_force`` [N])."""
        crocoddyl, _ = solvers()
        return crocoddyl.WrenchCone(np.eye(3), friction, cop_scale * np.asarray(self.size), 4,
                                    True, min_normal_force, _BIG)  # fmt: skip

    def ground_wrench(self, data: Any) -> np.ndarray:
        """The ground wrench on the foot (6,) [N, N·m] of a running node's data, at the sole
        origin in sole axes (the package's convention)."""
        f = data.differential.multibody.contacts.contacts["sole"].f
        return np.concatenate([f.linear, f.angular + np.cross(self.sole_centre, f.linear)])


def _pushed_actuation_class() -> type:
    crocoddyl, _ = solvers()

    class PushedActuation(crocoddyl.ActuationModelAbstract):  # type: ignore[misc, name-defined]
        """Joint torques plus a world force at a frame: ``τ = S u + J(q)ᵀ F``; its derivative
        in q by forward differences on the configuration manifold."""

        def __init__(self, state: Any, frame: int, force: np.ndarray) -> None:
            crocoddyl.ActuationModelAbstract.__init__(self, state, state.nv - 6)
            self.frame, self.force = frame, force
            self._model = state.pinocchio
            self._data = self._model.createData()
            self._S = np.zeros((state.nv, state.nv - 6))
            self._S[6:, :] = np.eye(state.nv - 6)

        def _push(self, q: np.ndarray) -> np.ndarray:
            J = pin.computeFrameJacobian(self._model, self._data, q, self.frame,
                                         pin.LOCAL_WORLD_ALIGNED)  # fmt: skip
            return J[:3].T @ self.force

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


_PUSHED: type | None = None


def _pushed_actuation(state: Any, frame: int, force: np.ndarray) -> Any:
    """A ``PushedActuation`` (the class is made on first use: crocoddyl is optional)."""
    global _PUSHED
    if _PUSHED is None:
        _PUSHED = _pushed_actuation_class()
    return _PUSHED(state, frame, force)
