"""LegModel: the robot's rigid-body model with the foot fixed to the ground (Pinocchio).

The one frame is the sole (the foot link's URDF frame, z up), which is the world while the foot
stays flat. The model is built fixed-base, so Pinocchio leaves the foot (the root link) out of
its mass, centre of mass, ``crba``, ``rnea`` and ``ccrba``; the foot's mass and centre of mass are
read from the URDF here and added where the ground reaction needs them.

Per control step, :meth:`LegModel.update` runs three Pinocchio passes once (``crba``,
``nonLinearEffects``, ``computeCentroidalMapTimeVariation``); everything else (the torques of an
acceleration, the ground reaction as an affine function of q̈) is a small matrix product on
preallocated buffers.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from msg_tools.errors import ConfigError, FrameNotFoundError
from msg_tools.paths import default_urdf

__all__ = ["LegModel", "fixed_root_inertia", "matvec_function"]


def matvec_function(n: int) -> Callable[..., np.ndarray]:
    """``f(M, x[, out])`` = ``M @ x`` for an (m, n) matrix, bit for bit, with less overhead.

    ``np.dot`` of a matrix and a vector makes the same ``cblas_dgemv`` call as ``np.matmul``
    (OpenBLAS maps its row-major no-transpose and matmul's column-major transpose of the same
    buffer onto one kernel) and costs ~0.25 µs less per call, a few per control step. With
    ``n == 1`` ``np.dot`` takes a scalar path instead of BLAS, so ``np.matmul`` is kept there.
    """
    return np.dot if n > 1 else np.matmul


def _rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    """URDF rotation: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr = math.cos(r), math.sin(r)
    cp, sp = math.cos(p), math.sin(p)
    cy, sy = math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _origin(element: ET.Element | None) -> tuple[np.ndarray, np.ndarray]:
    """(xyz (3,), R (3, 3)) of a URDF <origin> (identity if absent)."""
    if element is None:
        return np.zeros(3), np.eye(3)
    xyz = np.array([float(s) for s in element.get("xyz", "0 0 0").split()])
    rpy = [float(s) for s in element.get("rpy", "0 0 0").split()]
    return xyz, _rpy_matrix(rpy)


def fixed_root_inertia(urdf_path: str | Path, root_link: str) -> tuple[float, np.ndarray]:
    """Mass and centre of mass of a link plus everything welded to it by fixed joints.

    This is what a fixed-base Pinocchio model attaches to the universe and leaves out of its
    dynamics (the foot, and e.g. a sole plate fixed to it).

    Args:
        urdf_path: the URDF file.
        root_link: the link fixed to the ground.

    Returns:
        (mass [kg], centre of mass (3,) [m] in the root link's frame).

    Raises:
        FrameNotFoundError: ``root_link`` is not a link of the URDF.
    """
    robot = ET.parse(str(urdf_path)).getroot()
    links = {link.get("name"): link for link in robot.findall("link")}
    if root_link not in links:
        raise FrameNotFoundError(root_link, sorted(links))
    children: dict[str, list[ET.Element]] = {}
    for joint in robot.findall("joint"):
        if joint.get("type") == "fixed":
            children.setdefault(joint.find("parent").get("link"), []).append(joint)

    mass = 0.0
    moment = np.zeros(3)
    stack = [(root_link, np.zeros(3), np.eye(3))]  # link, its frame in the root frame
    while stack:
        name, p, R = stack.pop()
        inertial = links[name].find("inertial")
        if inertial is not None and inertial.find("mass") is not None:
            m = float(inertial.find("mass").get("value"))
            com, _ = _origin(inertial.find("origin"))
            mass += m
            moment += m * (p + R @ com)
        for joint in children.get(name, []):
            xyz, Rj = _origin(joint.find("origin"))
            stack.append((joint.find("child").get("link"), p + R @ xyz, R @ Rj))
    com = moment / mass if mass > 0.0 else np.zeros(3)
    return mass, com


class LegModel:
    """Rigid-body model of a leg standing on a fixed foot.

    Conventions: all vectors in the sole frame (= world while the foot is flat, z up); joint
    vectors in the order of :attr:`joint_names`; wrenches ``[fx, fy, fz, mx, my, mz]`` [N, N·m]
    of the ground reaction acting on the foot, moments about the sole origin.

    Equations (m: moving mass, m_f: foot mass, c, c_f their centres of mass, g the gravity
    vector, p and k_G the linear and angular momentum at the COM, ``[p; k_G] = Ag q̇``)::

        D(q) q̈ + h(q, q̇) + G(q) = τ
        ṗ   = Ag_lin q̈ + (dAg q̇)_lin        k̇_G = Ag_ang q̈ + (dAg q̇)_ang
        f   = ṗ - (m + m_f) g
        n_O = k̇_G + c × ṗ - (m c + m_f c_f) × g

    Call :meth:`update` once per step; the accessors then describe that state.

    Args:
        urdf_path: URDF file; ``None`` for the paper's leg.
        foot_link: the link on the ground; must be the URDF's root link.
        joint_names: joint order of every vector in and out of this class; ``None`` for the
            model's order. Must name each of the model's joints once (all 1-DoF).

    Raises:
        FrameNotFoundError: a name is not in the model.
        ConfigError: the model does not fit (foot not the root, joints missing or multi-DoF).
    """

    def __init__(
        self,
        urdf_path: str | Path | None = None,
        foot_link: str = "foot",
        joint_names: Sequence[str] | None = None,
    ) -> None:
        self.urdf_path = Path(urdf_path) if urdf_path is not None else default_urdf()
        self.foot_link = foot_link
        model = pin.buildModelFromUrdf(str(self.urdf_path))
        link_names = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
        root = model.frames[model.getFrameId(foot_link)] if model.existFrame(foot_link) else None
        if root is None:
            raise FrameNotFoundError(foot_link, link_names)
        if root.parentJoint != 0:
            raise ConfigError(
                f"foot_link='{foot_link}' must be the URDF root link (the foot is fixed to the "
                f"ground); the root here carries {link_names[0]!r}"
            )
        model_joints = list(model.names)[1:]
        for jid in range(1, model.njoints):
            if model.nqs[jid] != 1 or model.nvs[jid] != 1:
                raise ConfigError(
                    f"joint '{model.names[jid]}' has nq={model.nqs[jid]}, nv={model.nvs[jid]}; "
                    "only 1-DoF joints (revolute, prismatic) are supported"
                )
        if joint_names is None:
            joint_names = model_joints
        joint_names = tuple(joint_names)
        for name in joint_names:
            if name not in model_joints:
                raise FrameNotFoundError(name, model_joints)
        if len(set(joint_names)) != len(joint_names) or len(joint_names) != len(model_joints):
            raise ConfigError(
                f"joint_names={list(joint_names)} must name each model joint once: {model_joints}"
            )
        self.model = model
        self.data = model.createData()  # scratch space of this object only
        self.joint_names: tuple[str, ...] = joint_names
        self.nv = model.nv
        # perm[i]: Pinocchio velocity index of user joint i; None if the orders agree.
        perm = np.array([model.joints[model.getJointId(n)].idx_v for n in joint_names])
        self._perm = None if np.array_equal(perm, np.arange(self.nv)) else perm
        self._inv = None if self._perm is None else np.argsort(perm)

        self.foot_mass, foot_com = fixed_root_inertia(self.urdf_path, foot_link)
        self.foot_com = foot_com
        self.foot_com.flags.writeable = False
        self.moving_mass = float(pin.computeTotalMass(model))
        self.total_mass = self.moving_mass + self.foot_mass
        self.gravity = np.array(model.gravity.linear, dtype=float)
        self.gravity.flags.writeable = False

        def ordered(values: np.ndarray) -> np.ndarray:
            out = np.array(values, dtype=float)
            out = out if self._perm is None else out[self._perm]
            out.flags.writeable = False
            return out

        self.lower_limits = ordered(model.lowerPositionLimit)  # [rad] or [m]
        self.upper_limits = ordered(model.upperPositionLimit)
        self.velocity_limits = ordered(model.velocityLimit)  # [rad/s]
        self.effort_limits = ordered(model.effortLimit)  # [N·m]

        n = self.nv
        # Numpy views of the Pinocchio buffers the per-step passes fill (eigenpy returns views of
        # data's own storage, which never moves): fetching ``data.Ag`` & co. anew costs ~0.3 µs
        # each per step, ``data.com[0]`` 0.5 µs. Nothing else this class runs writes data.nle or
        # data.com (rnea and the gravity write data.tau and data.g), so those two are used as
        # they are when the joint orders agree.
        self._data_M = self.data.M
        self._data_nle = self.data.nle
        self._data_Ag = self.data.Ag
        self._data_dAg = self.data.dAg
        self._data_com = self.data.com[0]
        self._D = np.zeros((n, n))  # C order (data.M is F): the products of D stay as they were
        self._nle = self._data_nle if self._perm is None else np.zeros(n)
        # [Ag | dAg q̇] over a row [0 ... 0 1]: one product with the transfer matrix, whose last
        # column holds the gravity terms, gives [A | b] of the ground reaction (one numpy call
        # per step instead of five).
        self._momentum = np.zeros((7, n + 1))
        self._momentum[6, n] = 1.0
        self._Ag = self._momentum[:6, :n]
        self._dAgv = self._momentum[:6, n]
        self._dAgv_out = np.zeros(6)  # contiguous, for np.dot
        self._com = self._data_com
        self._wrench_map = np.zeros((6, n + 1))
        self._A = self._wrench_map[:, :n]
        self._b = self._wrench_map[:, n]
        # [T | -[M g; (m c + m_f c_f) × g]], T: momentum rate at the COM -> wrench at the sole
        self._transfer = np.zeros((6, 7))
        self._transfer[:, :6] = np.eye(6)
        self._transfer[:3, 6] = -self.total_mass * self.gravity
        self._gravity_list = self.gravity.tolist()
        self._foot_com_list = self.foot_com.tolist()
        self._q = np.zeros(n)  # Pinocchio order
        self._v = np.zeros(n)
        self._chol_ready = False
        self._updated = False
        self._views = {}
        for key in ("_D", "_nle", "_Ag", "_dAgv", "_com", "_A", "_b"):
            view = getattr(self, key).view()
            view.flags.writeable = False
            self._views[key] = view
        self._matvec = matvec_function(n)

    # -- per-step computation ------------------------------------------------------------------

    def update(self, q: np.ndarray, v: np.ndarray) -> None:
        """Compute D, h + G, the centroidal map and its rate, the COM and the ground-reaction map.

        Args:
            q: joint positions (n,) [rad].
            v: joint velocities (n,) [rad/s].
        """
        model, data = self.model, self.data
        qp, vp, p = self._q, self._v, self._perm
        if p is None:
            qp[:] = q
            vp[:] = v
        else:
            qp[p] = q
            vp[p] = v
        # Results are read from the views of data's buffers, not from the returned copies.
        pin.crba(model, data, qp)  # symmetric in Pinocchio 4
        pin.nonLinearEffects(model, data, qp, vp)
        pin.computeCentroidalMapTimeVariation(model, data, qp, vp)  # Ag, dAg, com[0]
        if p is None:
            self._D[:] = self._data_M
            # self._nle is data.nle
            self._Ag[:] = self._data_Ag
        else:
            self._D[:] = self._data_M[np.ix_(p, p)]
            self._nle[:] = self._data_nle[p]
            self._Ag[:] = self._data_Ag[:, p]
        # np.dot into a contiguous buffer and a copy cost less than np.matmul into the column
        dAgv = self._dAgv_out
        self._matvec(self._data_dAg, vp, dAgv)
        self._dAgv[:] = dAgv
        self._chol_ready = False
        self._updated = True
        self._build_ground_reaction(*self._data_com.tolist())  # self._com is data.com[0]

    def _build_ground_reaction(self, cx: float, cy: float, cz: float) -> None:
        """A, b of the ground reaction wrench on the foot at the sole origin: w = A q̈ + b.

        ``[f; n_O] = T [ṗ; k̇_G] - [M g; (m c + m_f c_f) × g]`` with ``T = [[I, 0], [[c]x, I]]``,
        as ``[A | b] = [T | -[M g; r × g]] [[Ag, dAg q̇], [0, 1]]``, c = (cx, cy, cz) [m].
        """
        # Python floats: scalar maths on numpy scalars costs ~10x more.
        gx, gy, gz = self._gravity_list
        m, mf = self.moving_mass, self.foot_mass
        fx, fy, fz = self._foot_com_list
        rx, ry, rz = m * cx + mf * fx, m * cy + mf * fy, m * cz + mf * fz  # m c + m_f c_f
        T = self._transfer
        T[3, 1], T[3, 2], T[4, 0], T[4, 2], T[5, 0], T[5, 1] = -cz, cy, cz, -cx, -cy, cx
        T[3, 6], T[4, 6], T[5, 6] = rz * gy - ry * gz, rx * gz - rz * gx, ry * gx - rx * gy
        np.dot(T, self._momentum, self._wrench_map)  # the cblas_dgemm call of np.matmul, sooner

    # -- accessors (valid until the next update; read-only views of internal buffers) -----------

    @property
    def D(self) -> np.ndarray:  # noqa: N802 (the paper's name)
        """Joint-space inertia matrix D(q) (n, n) [kg·m²], symmetric."""
        return self._views["_D"]

    @property
    def nle(self) -> np.ndarray:
        """h(q, q̇) + G(q) (n,) [N·m]: Coriolis, centrifugal and gravity torques."""
        return self._views["_nle"]

    @property
    def centroidal_map(self) -> np.ndarray:
        """Ag (6, n): [linear; angular] momentum at the COM of the moving part = Ag q̇."""
        return self._views["_Ag"]

    @property
    def centroidal_bias(self) -> np.ndarray:
        """dAg q̇ (6,): the momentum rate at q̈ = 0 (without gravity)."""
        return self._views["_dAgv"]

    @property
    def com(self) -> np.ndarray:
        """Centre of mass of the moving part (everything but the foot) (3,) [m]."""
        return self._views["_com"]

    def total_com(self) -> np.ndarray:
        """Centre of mass of the whole robot, foot included (3,) [m]."""
        return (self.moving_mass * self._com + self.foot_mass * self.foot_com) / self.total_mass

    def ground_reaction_affine(self) -> tuple[np.ndarray, np.ndarray]:
        """The ground reaction on the foot as an affine function of q̈: ``w = A q̈ + b``.

        Returns:
            (A (6, n), b (6,)): read-only views, valid until the next :meth:`update`.
        """
        return self._views["_A"], self._views["_b"]

    def ground_reaction(self, qdd: np.ndarray) -> np.ndarray:
        """Ground reaction wrench on the foot (6,) [N, N·m] for the acceleration ``qdd``."""
        return self._A @ qdd + self._b

    def tau(self, qdd: np.ndarray) -> np.ndarray:
        """Joint torques (n,) [N·m] giving ``qdd`` [rad/s²]: D q̈ + h + G (Eq. 1)."""
        return self._matvec(self._D, qdd) + self._nle

    def qdd_from_tau(self, tau: np.ndarray) -> np.ndarray:
        """Joint accelerations (n,) [rad/s²] that ``tau`` [N·m] produces (solves D q̈ = τ - h - G).

        Uses Pinocchio's sparse Cholesky factorisation of D (computed once per update).
        """
        model, data = self.model, self.data
        if not self._chol_ready:
            data.M[:] = self._D if self._perm is None else self._D[np.ix_(self._inv, self._inv)]
            pin.cholesky.decompose(model, data)
            self._chol_ready = True
        rhs = np.asarray(tau, dtype=float) - self._nle
        if self._perm is None:
            return pin.cholesky.solve(model, data, rhs)
        return pin.cholesky.solve(model, data, rhs[self._inv])[self._perm]

    def joint_frame(self, joint: str) -> tuple[np.ndarray, np.ndarray]:
        """Pose of a joint's frame (its child link's frame) in the sole frame, at the last update.

        Returns:
            (rotation (3, 3), position (3,) [m]), copies.

        Raises:
            FrameNotFoundError: ``joint`` is not a joint of the model.
        """
        if not self.model.existJointName(joint):
            raise FrameNotFoundError(joint, list(self.model.names)[1:])
        placement = self.data.oMi[self.model.getJointId(joint)]  # set by the centroidal pass
        return placement.rotation.copy(), placement.translation.copy()

    def joint_axis(self, joint: str) -> tuple[np.ndarray, np.ndarray]:
        """Origin (3,) [m] and unit rotation axis (3,) of a joint in the sole frame, at the last
        update; the axis is zero for a joint that does not rotate (prismatic).

        Raises:
            FrameNotFoundError: ``joint`` is not a joint of the model.
        """
        rotation, origin = self.joint_frame(joint)
        local = np.array(self.data.joints[self.model.getJointId(joint)].S, dtype=float)[3:6]
        axis = rotation @ local
        norm = float(np.linalg.norm(axis))
        return origin, (axis / norm if norm > 0.0 else axis)

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """G(q) (n,) [N·m] without touching the per-step buffers."""
        qp = np.empty(self.nv)
        if self._perm is None:
            qp[:] = q
        else:
            qp[self._perm] = q
        g = pin.computeGeneralizedGravity(self.model, self.data, qp)
        return g.copy() if self._perm is None else g[self._perm]

    def rnea(self, q: np.ndarray, v: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Inverse dynamics (n,) [N·m] by Pinocchio's RNEA, independent of :meth:`update`."""
        qp, vp, ap = (np.empty(self.nv) for _ in range(3))
        for dst, src in ((qp, q), (vp, v), (ap, qdd)):
            if self._perm is None:
                dst[:] = src
            else:
                dst[self._perm] = src
        tau = pin.rnea(self.model, self.data, qp, vp, ap)
        return tau.copy() if self._perm is None else tau[self._perm]
