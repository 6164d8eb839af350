"""The simulated leg: PyBullet under a small, ROS-free API.

``Simulator(config).step(torques) -> Observation`` advances one ``dt`` with joint torques and
the scheduled pushes, then returns the state. Conventions (docs/DESIGN.md): observation k is the
state at ``t_k = k * dt``; what is applied during step k acts from ``t_k`` to ``t_{k+1}``.
Frames: ``world`` (z up) and ``sole`` = the foot link's URDF frame. Wrenches are
``[fx, fy, fz, mx, my, mz]`` [N, N·m].

PyBullet traps handled here (see /work/shared/FACTS.md): the default velocity motors are released,
the default link damping is removed, inertias come from the URDF, the base pose PyBullet reports is
the base link's centre of mass (converted to the URDF frame), and external forces last one step
(re-applied every step from the schedule). Every call passes ``physicsClientId`` so that several
simulators live in one process.

Actuators: ideal torque sources by default. With ``actuator_delay`` and/or
``actuator_time_constant`` (see :class:`SimConfig`) each joint's command, clamped to the effort
limits, goes through a pure delay of whole steps and then a first-order lag, discretized exactly
for a command held over each step; the torque PyBullet applies (and ``Observation.tau_applied``
reports) is the lag's exact mean over the step.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from msg_tools.errors import ConfigError, FrameNotFoundError
from msg_tools.geometry import zmp_from_wrench
from msg_tools.paths import ROBOT_JOINTS, default_urdf

from .push import AppliedForce, Push, PushSchedule
from .pybullet_quiet import p

#: First pose of the paper's squat [rad], in ROBOT_JOINTS order.
DEFAULT_INITIAL_POSITIONS: tuple[float, ...] = (0.0, 0.2, -0.4, 0.2, 0.0)


#: Distance [m] below which a contact point counts as touching even without force (step 0).
_TOUCH_DISTANCE = 1e-6


def _default_urdf_path() -> str:
    return str(default_urdf())


@dataclass(frozen=True)
class SimConfig:
    """Simulator settings; validated at construction.

    Attributes:
        urdf_path: robot description; ``""`` means the package's ``urdf/apc_leg.urdf``.
        joint_names: actuated joints, in the order of torques and observations.
        initial_positions: joint positions of ``reset()`` [rad], same order.
        time_step: physics step ``dt`` [s].
        gravity: magnitude of gravity along -z [m/s²] (0 for free-floating tests).
        lateral_friction: Coulomb friction coefficient of ground and sole [-].
        spinning_friction: torsional friction of ground and sole [m] (PyBullet's unit).
        rolling_friction: rolling friction of ground and sole [m].
        fall_tilt_deg: foot tilt beyond which the robot counts as fallen [deg].
        gui: open the PyBullet GUI (one per process) instead of DIRECT.
        foot_link: the base link whose URDF frame is the ``sole`` frame.
        ankle_sensor_joint: joint carrying the 6-axis force/torque sensor.
        max_push_force: largest accepted push force norm [N].
        ground: whether there is a ground plane; without it the robot floats (momentum tests).
        actuator_time_constant: time constant T of each joint's first-order torque response
            [s], in [0, 10]; 0 = ideal torque source (the default). The command, clamped to the
            effort limits first (the limits are those of the command, at the driver), drives
            dτ/dt = (τ_cmd - τ) / T; the command is held over a step, so the response is
            exact: τ(t_k+1) = τ_cmd + (τ(t_k) - τ_cmd) e^(-dt/T), and the torque applied during
            step k is its mean over the step, τ_cmd + (τ(t_k) - τ_cmd) (T/dt)(1 - e^(-dt/T)),
            which stays within the limits. The actuator starts in steady state with the first
            command after a reset (the robot starts at rest, held by its motors).
        actuator_delay: pure delay of each joint's command before the lag [s], in [0, 1], a
            whole number of time steps; 0 = none (the default). The first command after a reset
            fills the delay line (held before it).

    Raises:
        ConfigError: a value is out of range; the message names field, value and bound.
    """

    urdf_path: str = field(default_factory=_default_urdf_path)
    joint_names: tuple[str, ...] = ROBOT_JOINTS
    initial_positions: tuple[float, ...] = DEFAULT_INITIAL_POSITIONS
    time_step: float = 0.001
    gravity: float = 9.81
    lateral_friction: float = 0.8
    spinning_friction: float = 0.0
    rolling_friction: float = 0.0
    fall_tilt_deg: float = 15.0
    gui: bool = False
    foot_link: str = "foot"
    ankle_sensor_joint: str = "ankle_roll"
    max_push_force: float = 50.0
    ground: bool = True
    actuator_time_constant: float = 0.0
    actuator_delay: float = 0.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "urdf_path", str(self.urdf_path) if self.urdf_path else _default_urdf_path())
        if not Path(self.urdf_path).is_file():
            raise ConfigError(f"urdf_path='{self.urdf_path}' is not a file")
        set_(self, "joint_names", tuple(str(n) for n in self.joint_names))
        if not self.joint_names:
            raise ConfigError("joint_names=() must name at least one joint")
        if len(set(self.joint_names)) != len(self.joint_names):
            raise ConfigError(f"joint_names={list(self.joint_names)} has duplicates")
        set_(self, "initial_positions", tuple(float(x) for x in self.initial_positions))
        if len(self.initial_positions) != len(self.joint_names):
            raise ConfigError(
                f"initial_positions has {len(self.initial_positions)} values, must have "
                f"{len(self.joint_names)} (one per joint of joint_names)"
            )
        for i, x in enumerate(self.initial_positions):
            if not math.isfinite(x):
                raise ConfigError(f"initial_positions[{i}]={x} must be finite")
        self._check_range("time_step", 0.0, 0.01, low_open=True)
        self._check_range("gravity", 0.0, 100.0)
        self._check_range("lateral_friction", 0.0, 10.0)
        self._check_range("spinning_friction", 0.0, 1.0)
        self._check_range("rolling_friction", 0.0, 1.0)
        self._check_range("fall_tilt_deg", 0.0, 90.0, low_open=True)
        self._check_range("max_push_force", 0.0, 1e4, low_open=True)
        self._check_range("actuator_time_constant", 0.0, 10.0)
        self._check_range("actuator_delay", 0.0, 1.0)
        steps = self.actuator_delay / self.time_step
        if abs(steps - round(steps)) > 1e-6:
            raise ConfigError(
                f"actuator_delay={self.actuator_delay} must be a whole number of "
                f"time_step={self.time_step} steps"
            )
        for name in ("gui", "ground"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name}={getattr(self, name)!r} must be a bool")
        for name in ("foot_link", "ankle_sensor_joint"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ConfigError(f"{name}={getattr(self, name)!r} must be a non-empty name")

    def _check_range(self, name: str, low: float, high: float, low_open: bool = False) -> None:
        value = getattr(self, name)
        try:
            value = float(value)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{name}={value!r} must be a number") from exc
        object.__setattr__(self, name, value)
        low_ok = value > low if low_open else value >= low
        if not (math.isfinite(value) and low_ok and value <= high):
            bound = f"> {low}" if low_open else f">= {low}"
            raise ConfigError(f"{name}={value} must be {bound} and <= {high}")

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> SimConfig:
        """Build from flat ROS-style parameters named like the fields (lists become tuples).

        Raises:
            ConfigError: an unknown key (the message lists the valid ones) or a bad value.
        """
        valid = [f.name for f in fields(cls)]
        unknown = sorted(set(params) - set(valid))
        if unknown:
            raise ConfigError(
                f"unknown sim parameter(s) {', '.join(unknown)}; valid: {', '.join(valid)}"
            )
        kwargs = {k: tuple(v) if isinstance(v, (list, tuple)) else v for k, v in params.items()}
        return cls(**kwargs)

    @property
    def actuator_delay_steps(self) -> int:
        """``actuator_delay`` in whole steps."""
        return int(round(self.actuator_delay / self.time_step))

    @property
    def ideal_actuators(self) -> bool:
        """No delay and no lag: the clamped command is the applied torque."""
        return self.actuator_time_constant == 0.0 and self.actuator_delay == 0.0


@dataclass(frozen=True)
class ActuatorState:
    """What the actuator model holds between steps (for a snapshot, e.g. the sweep's).

    n is the number of joints, d the delay in steps.

    Attributes:
        lag: the lag's output at the current time (n,) [N·m].
        delay_line: the delayed commands (d, n) [N·m], oldest (applied next) first.
        started: a command has been taken since the last reset (else the next one sets the
            steady state).
    """

    lag: np.ndarray
    delay_line: np.ndarray
    started: bool


@dataclass(frozen=True)
class Observation:
    """State of the simulated robot at ``time`` (after ``step`` steps).

    n is the number of joints (5, DESIGN order). Arrays are float64 unless noted.

    Attributes:
        time: sim time ``step * dt`` [s].
        step: step index k.
        q: joint positions (n,) [rad].
        v: joint velocities (n,) [rad/s].
        tau_applied: torques applied during the last step (n,) [N·m]: the command after
            replacement of non-finite values by zero, clamping and (when configured) the
            actuator's delay and lag (its mean over the step).
        clamped: (n,) bool, the last step's command exceeded the effort limit on that joint.
        foot_wrench: ground reaction on the foot (6,) [N, N·m], at the sole origin, sole axes;
            ZMP = (-my/fz, mx/fz) [m]. It is the contact force of the last step; at step 0,
            before anything is simulated, it is the reaction that holds the robot at rest in
            its initial pose (the weight at the ground projection of the COM) if the sole
            touches the ground, else zero.
        ankle_wrench: ankle F/T sensor (6,) [N, N·m]: the wrench the foot exerts on the leg, at
            the ankle joint (0.04 m above the sole), in ``ankle_link`` axes (they turn with the
            ankle roll angle), over the last step (zero at step 0). This is PyBullet's joint
            reaction of ``ankle_roll`` as reported, with the convention measured: at rest
            ``fz = +(total weight - foot weight)`` (the foot pushes the leg up); a steady push
            +x on the trunk gives ``fx < 0``; ``mx`` includes the ankle-roll motor torque.
            Ground reaction from it (foot at rest): ``F_ground = F + m_foot g`` upward, moments
            moved to the sole and the foot's weight moment removed.
        foot_position: sole origin in world (3,) [m].
        foot_orientation: sole orientation in world, quaternion (4,) xyzw.
        foot_tilt: angle between the sole's z axis and world z [rad].
        contact: the foot touches the ground (a contact point with positive normal force or no
            gap; at step 0 geometric contact only).
        fallen: foot tilt above ``fall_tilt_deg`` or a link other than the foot on the ground.
        push_force: sum of the push forces acting on step ``step`` (3,) [N], world axes.
        push_link: pushed link on step ``step`` ('' if none, comma-separated if several).
        nonfinite: (n,) bool, the last step's command was NaN/inf there (replaced by 0).
    """

    time: float
    step: int
    q: np.ndarray
    v: np.ndarray
    tau_applied: np.ndarray
    clamped: np.ndarray
    foot_wrench: np.ndarray
    ankle_wrench: np.ndarray
    foot_position: np.ndarray
    foot_orientation: np.ndarray
    foot_tilt: float
    contact: bool
    fallen: bool
    push_force: np.ndarray
    push_link: str
    nonfinite: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    @property
    def zmp_in_sole(self) -> np.ndarray:
        """Centre of pressure (2,) [m] in the sole frame; NaN without contact (fz <= 0)."""
        zmp = zmp_from_wrench(self.foot_wrench, math.ulp(0.0))  # any fz > 0
        return np.full(2, np.nan) if zmp is None else zmp


class Simulator:
    """The leg on a ground plane in PyBullet, stepped with joint torques.

    Args:
        config: settings; defaults are the paper's.

    Raises:
        ConfigError: the URDF does not match the configuration (joint, foot or sensor names,
            initial positions outside the joint limits).
    """

    def __init__(self, config: SimConfig | None = None) -> None:
        self._config = config if config is not None else SimConfig()
        self._dt = self._config.time_step
        self._client = p.connect(p.GUI if self._config.gui else p.DIRECT)
        if self._client < 0:
            raise ConfigError("gui=True but PyBullet could not open a GUI (only one per process)")
        self._tilt_cos = math.cos(math.radians(self._config.fall_tilt_deg))
        self._n = len(self._config.joint_names)
        self._step_count = 0
        self._tau = np.zeros(self._n)
        self._clamped = np.zeros(self._n, dtype=bool)
        self._nonfinite = np.zeros(self._n, dtype=bool)
        self._ideal = self._config.ideal_actuators
        time_constant = self._config.actuator_time_constant
        if time_constant > 0.0:
            keep = math.exp(-self._dt / time_constant)
            # Per step: the lag's output keeps ``keep`` of its distance to the command at the
            # step's end and ``mean`` of it on average over the step (exact for a held command).
            self._lag_keep = keep
            self._lag_mean = time_constant / self._dt * (1.0 - keep)
        self._delay_steps = self._config.actuator_delay_steps
        self._lag = np.zeros(self._n)
        self._delay_line = np.zeros((self._delay_steps, self._n))
        self._delay_head = 0
        self._actuator_started = False
        self.clamp_count = 0  #: steps on which at least one torque was clamped
        self.nonfinite_count = 0  #: steps on which at least one torque was NaN/inf
        try:
            self._build(self._config.initial_positions)
        except Exception:
            p.disconnect(physicsClientId=self._client)
            raise
        self._schedule = PushSchedule(
            dt=self._dt, links=self._link_names, max_force=self._config.max_push_force
        )

    # -- construction --------------------------------------------------------------------------

    def _build(self, q0: Sequence[float]) -> None:
        """(Re)create the world: ground, robot at rest with the sole on the ground at ``q0``."""
        cfg, cid = self._config, self._client
        p.resetSimulation(physicsClientId=cid)
        p.setTimeStep(self._dt, physicsClientId=cid)
        p.setGravity(0.0, 0.0, -cfg.gravity, physicsClientId=cid)
        friction = {
            "lateralFriction": cfg.lateral_friction,
            "spinningFriction": cfg.spinning_friction,
            "rollingFriction": cfg.rolling_friction,
        }
        self._plane = -1
        if cfg.ground:
            shape = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
            self._plane = p.createMultiBody(0.0, shape, physicsClientId=cid)
            p.changeDynamics(self._plane, -1, **friction, physicsClientId=cid)
        robot = p.loadURDF(
            cfg.urdf_path,
            useFixedBase=False,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=cid,
        )
        self._robot = robot
        base_name = p.getBodyInfo(robot, physicsClientId=cid)[0].decode()
        if base_name != cfg.foot_link:
            raise ConfigError(
                f"foot_link='{cfg.foot_link}' must be the URDF's base link '{base_name}'"
            )
        links = {base_name: -1}
        joints: dict[str, int] = {}
        lower, upper, effort = {}, {}, {}
        for j in range(p.getNumJoints(robot, physicsClientId=cid)):
            info = p.getJointInfo(robot, j, physicsClientId=cid)
            name = info[1].decode()
            links[info[12].decode()] = j
            if info[2] != p.JOINT_FIXED:
                joints[name] = j
                lower[name], upper[name] = info[8], info[9]
                # An effort of 0 in a URDF means "no limit".
                effort[name] = info[10] if info[10] > 0.0 else math.inf
        self._link_names = tuple(links)
        self._link_index = links
        for name in cfg.joint_names:
            if name not in joints:
                raise ConfigError(str(FrameNotFoundError(name, list(joints))))
        if cfg.ankle_sensor_joint not in joints:
            raise ConfigError(
                f"ankle_sensor_joint: {FrameNotFoundError(cfg.ankle_sensor_joint, list(joints))}"
            )
        self._joint_index = [joints[name] for name in cfg.joint_names]
        self._effort = np.array([effort[name] for name in cfg.joint_names])
        self._lower = np.array([lower[name] for name in cfg.joint_names])
        self._upper = np.array([upper[name] for name in cfg.joint_names])
        q0 = np.asarray(q0, dtype=float)
        for i, name in enumerate(cfg.joint_names):
            if lower[name] < upper[name] and not lower[name] <= q0[i] <= upper[name]:
                raise ConfigError(
                    f"initial position of {name}={q0[i]} rad must be within "
                    f"[{lower[name]}, {upper[name]}]"
                )

        # Release the default velocity motors so that TORQUE_CONTROL acts alone.
        p.setJointMotorControlArray(
            robot,
            self._joint_index,
            p.VELOCITY_CONTROL,
            forces=[0.0] * self._n,
            physicsClientId=cid,
        )
        masses = 0.0
        for link in links.values():
            p.changeDynamics(
                robot,
                link,
                linearDamping=0.0,
                angularDamping=0.0,
                jointDamping=0.0,
                physicsClientId=cid,
            )
            masses += p.getDynamicsInfo(robot, link, physicsClientId=cid)[0]
        self._total_mass = masses
        p.changeDynamics(robot, -1, **friction, physicsClientId=cid)
        self._sensor_joint = joints[cfg.ankle_sensor_joint]
        p.enableJointForceTorqueSensor(robot, self._sensor_joint, True, physicsClientId=cid)
        # Where the sensor's reading sits in the getJointStates() answer (None: ask separately).
        self._sensor_slot = (
            self._joint_index.index(self._sensor_joint)
            if self._sensor_joint in self._joint_index
            else None
        )

        # Base COM in the base URDF frame: PyBullet places and reports the COM, not the frame.
        info = p.getDynamicsInfo(robot, -1, physicsClientId=cid)
        self._base_com_local = np.array(info[3])
        self._base_com_orn_local = info[4]
        inv_pos, inv_orn = p.invertTransform(info[3], info[4])
        self._com_to_frame = (inv_pos, inv_orn)
        for j, q in zip(self._joint_index, q0, strict=True):
            p.resetJointState(robot, j, float(q), 0.0, physicsClientId=cid)
        # Sole frame at the world origin: the base COM then sits at its local offset.
        com_pos, com_orn = p.multiplyTransforms(
            (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), info[3], info[4]
        )
        p.resetBasePositionAndOrientation(robot, com_pos, com_orn, physicsClientId=cid)
        p.resetBaseVelocity(robot, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), physicsClientId=cid)
        # Contact points at rest, so that observation 0 knows what touches the ground (its
        # contact forces stay zero: they come from a step).
        p.performCollisionDetection(physicsClientId=cid)
        self._link_masses = [
            p.getDynamicsInfo(robot, link, physicsClientId=cid)[0] for link in links.values()
        ]

    # -- properties ----------------------------------------------------------------------------

    @property
    def config(self) -> SimConfig:
        """The settings this simulator was built with."""
        return self._config

    @property
    def link_names(self) -> tuple[str, ...]:
        """Every link, the base (``foot``) first."""
        return self._link_names

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Actuated joints in torque/observation order."""
        return self._config.joint_names

    @property
    def effort_limits(self) -> np.ndarray:
        """Effort limits from the URDF (n,) [N·m] (a copy)."""
        return self._effort.copy()

    @property
    def position_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper joint limits from the URDF (n,), (n,) [rad] (copies)."""
        return self._lower.copy(), self._upper.copy()

    @property
    def time(self) -> float:
        """Sim time ``step_count * dt`` [s]."""
        return self._step_count * self._dt

    @property
    def dt(self) -> float:
        """Physics step [s]."""
        return self._dt

    @property
    def step_count(self) -> int:
        """Steps since the last reset."""
        return self._step_count

    @property
    def total_mass(self) -> float:
        """Mass of the robot [kg]."""
        return self._total_mass

    @property
    def client_id(self) -> int:
        """PyBullet physics client of this simulator."""
        return self._client

    @property
    def robot_id(self) -> int:
        """PyBullet body id of the robot."""
        return self._robot

    @property
    def pushes(self) -> tuple[Push, ...]:
        """Every push scheduled since the last reset (running ones cut short by a cancel)."""
        return self._schedule.pushes

    @property
    def active_pushes(self) -> tuple[AppliedForce, ...]:
        """``(link, force [N] world, offset [m] link)`` of each push the next step applies."""
        return self._schedule.forces_at(self._step_count)

    # -- control -------------------------------------------------------------------------------

    def reset(self, q0: Iterable[float] | None = None) -> Observation:
        """Rebuild the world: joints at ``q0`` (default ``initial_positions``) at rest, sole on
        the ground, time 0, pushes cleared, counters zeroed.

        Raises:
            ConfigError: ``q0`` has the wrong length, non-finite values or is out of limits.
        """
        q = self._config.initial_positions if q0 is None else tuple(float(x) for x in q0)
        if len(q) != self._n or not all(math.isfinite(x) for x in q):
            raise ConfigError(f"q0={list(q)} must be {self._n} finite joint positions [rad]")
        self._build(q)
        self._step_count = 0
        self._tau[:] = 0.0
        self._clamped[:] = False
        self._nonfinite[:] = False
        self._lag[:] = 0.0
        self._delay_line[:] = 0.0
        self._delay_head = 0
        self._actuator_started = False
        self.clamp_count = 0
        self.nonfinite_count = 0
        self._schedule.clear()
        return self.observe()

    def actuator_state(self) -> ActuatorState:
        """A copy of the actuator model's state (restore it with :meth:`restore_actuator`)."""
        line = np.roll(self._delay_line, -self._delay_head, axis=0)
        return ActuatorState(self._lag.copy(), line, self._actuator_started)

    def restore_actuator(self, state: ActuatorState) -> None:
        """Put the actuator model back in ``state`` (after a ``reset`` + PyBullet restore).

        Raises:
            ValueError: ``state`` does not have this simulator's shapes (a programming error).
        """
        if state.lag.shape != self._lag.shape or state.delay_line.shape != self._delay_line.shape:
            raise ValueError(
                f"actuator state of shapes {state.lag.shape}, {state.delay_line.shape}, expected "
                f"{self._lag.shape}, {self._delay_line.shape}"
            )
        self._lag[:] = state.lag
        self._delay_line[:] = state.delay_line
        self._delay_head = 0
        self._actuator_started = bool(state.started)

    def add_push(self, push: Push) -> None:
        """Schedule ``push``; a start at or after the next step (``time``) is accepted.

        Raises:
            PushRejectedError: unknown link, force above ``max_push_force``, start in the past,
                overlap with a push on the same link.
        """
        self._schedule.add(push, now_step=self._step_count)

    def cancel_pushes(self) -> None:
        """Drop pending pushes; running ones end now (not applied on the next step)."""
        self._schedule.cancel(self._step_count)

    def step(self, torques: Iterable[float]) -> Observation:
        """Apply ``torques`` and the scheduled pushes for one ``dt``, then observe.

        Torques above the effort limits are clamped (``clamped``); NaN/inf entries are replaced by
        zero (``nonfinite``). Numerical trouble never raises. With an actuator model (delay,
        lag) the clamped command enters it and its output is applied (``tau_applied``).

        Args:
            torques: joint torques (n,) [N·m] in ``joint_names`` order.

        Raises:
            ValueError: ``torques`` does not have n entries (a programming error).
        """
        tau = np.array(torques, dtype=float).reshape(-1)
        if tau.shape[0] != self._n:
            raise ValueError(f"torques has {tau.shape[0]} entries, expected {self._n}")
        nonfinite = ~np.isfinite(tau)
        if nonfinite.any():
            tau[nonfinite] = 0.0
            self.nonfinite_count += 1
        clamped = np.abs(tau) > self._effort
        if clamped.any():
            np.clip(tau, -self._effort, self._effort, out=tau)
            self.clamp_count += 1
        if not self._ideal:
            tau = self._actuate(tau)
        self._tau, self._clamped, self._nonfinite = tau, clamped, nonfinite

        cid, robot = self._client, self._robot
        p.setJointMotorControlArray(
            robot, self._joint_index, p.TORQUE_CONTROL, forces=tau.tolist(), physicsClientId=cid
        )
        for link, force, offset in self._schedule.forces_at(self._step_count):
            p.applyExternalForce(
                robot,
                self._link_index[link],
                force,
                self._point_on_link(link, offset),
                p.WORLD_FRAME,
                physicsClientId=cid,
            )
        p.stepSimulation(physicsClientId=cid)
        self._step_count += 1
        return self.observe()

    def _actuate(self, command: np.ndarray) -> np.ndarray:
        """The torque (n,) [N·m] the actuators apply this step for the clamped ``command``."""
        if not self._actuator_started:
            # Steady state with the first command: the motors held the robot before t = 0.
            self._lag[:] = command
            self._delay_line[:] = command
            self._actuator_started = True
        if self._delay_steps:
            head = self._delay_head
            delayed = self._delay_line[head].copy()
            self._delay_line[head] = command
            self._delay_head = (head + 1) % self._delay_steps
            command = delayed
        if self._config.actuator_time_constant == 0.0:
            return command
        error = self._lag - command
        applied = command + self._lag_mean * error
        self._lag[:] = command + self._lag_keep * error
        return applied

    def _link_frame(self, link: str) -> tuple[Sequence[float], Sequence[float]]:
        """World pose (position [m], quaternion xyzw) of ``link``'s URDF frame."""
        index = self._link_index[link]
        if index < 0:
            pos, orn = p.getBasePositionAndOrientation(self._robot, physicsClientId=self._client)
            return p.multiplyTransforms(pos, orn, *self._com_to_frame)
        state = p.getLinkState(
            self._robot, index, computeForwardKinematics=True, physicsClientId=self._client
        )
        return state[4], state[5]

    def link_pose(self, link: str) -> tuple[np.ndarray, np.ndarray]:
        """World pose of ``link``'s URDF frame: position (3,) [m], quaternion (4,) xyzw.

        Raises:
            FrameNotFoundError: ``link`` is not a link of the robot.
        """
        if link not in self._link_index:
            raise FrameNotFoundError(link, self._link_names)
        pos, orn = self._link_frame(link)
        return np.array(pos), np.array(orn)

    def _point_on_link(self, link: str, offset: Sequence[float]) -> Sequence[float]:
        """World position [m] of ``offset`` given in ``link``'s URDF frame."""
        pos, orn = self._link_frame(link)
        if offset[0] == 0.0 and offset[1] == 0.0 and offset[2] == 0.0:
            return pos
        return p.multiplyTransforms(pos, orn, offset, (0.0, 0.0, 0.0, 1.0))[0]

    # -- observation ---------------------------------------------------------------------------

    def observe(self) -> Observation:
        """The current state, without stepping."""
        cid, robot = self._client, self._robot
        states = p.getJointStates(robot, self._joint_index, physicsClientId=cid)
        q = np.array([s[0] for s in states])
        v = np.array([s[1] for s in states])
        if self._sensor_slot is not None:
            ankle = states[self._sensor_slot][2]
        else:
            ankle = p.getJointState(robot, self._sensor_joint, physicsClientId=cid)[2]

        com_pos, com_orn = p.getBasePositionAndOrientation(robot, physicsClientId=cid)
        foot_pos, foot_orn = p.multiplyTransforms(com_pos, com_orn, *self._com_to_frame)
        R = p.getMatrixFromQuaternion(foot_orn)  # row-major 3x3, sole axes in world
        ox, oy, oz = foot_pos

        # Ground reaction on the robot: normal along the ground's normal (pointing at the robot)
        # plus both friction directions, as signed by PyBullet (checked: under a steady push
        # they cancel it). Moments about the sole origin.
        fx = fy = fz = mx = my = mz = 0.0
        other_contact = False
        foot_contact = False
        if self._plane >= 0:
            for c in p.getContactPoints(robot, self._plane, physicsClientId=cid):
                # PyBullet also lists points within its contact margin (positive distance,
                # zero force): those do not touch.
                touching = c[9] > 0.0 or c[8] <= _TOUCH_DISTANCE
                if c[3] != -1:
                    other_contact = other_contact or touching
                    continue
                foot_contact = foot_contact or touching
                n, fn = c[7], c[9]
                d1, f1, d2, f2 = c[11], c[10], c[13], c[12]
                cx = fn * n[0] + f1 * d1[0] + f2 * d2[0]
                cy = fn * n[1] + f1 * d1[1] + f2 * d2[1]
                cz = fn * n[2] + f1 * d1[2] + f2 * d2[2]
                rx, ry, rz = c[6][0] - ox, c[6][1] - oy, c[6][2] - oz
                fx += cx
                fy += cy
                fz += cz
                mx += ry * cz - rz * cy
                my += rz * cx - rx * cz
                mz += rx * cy - ry * cx
        if self._step_count == 0 and foot_contact and fz == 0.0:
            # No step yet, so no solver force: the static reaction of the pose at rest.
            com, _ = self.center_of_mass()
            fz = self._total_mass * self._config.gravity
            rx, ry = com[0] - ox, com[1] - oy
            mx, my = ry * fz, -rx * fz
        # World -> sole axes: R^T.
        wrench = np.array(
            [
                R[0] * fx + R[3] * fy + R[6] * fz,
                R[1] * fx + R[4] * fy + R[7] * fz,
                R[2] * fx + R[5] * fy + R[8] * fz,
                R[0] * mx + R[3] * my + R[6] * mz,
                R[1] * mx + R[4] * my + R[7] * mz,
                R[2] * mx + R[5] * my + R[8] * mz,
            ]
        )
        cos_tilt = max(-1.0, min(1.0, R[8]))
        fallen = other_contact or cos_tilt < self._tilt_cos

        forces = self._schedule.forces_at(self._step_count)
        if not forces:
            push_force = np.zeros(3)
            push_link = ""
        elif len(forces) == 1:
            push_force = np.array(forces[0][1])
            push_link = forces[0][0]
        else:
            push_force = np.sum([f[1] for f in forces], axis=0)
            push_link = ",".join(f[0] for f in forces)

        return Observation(
            time=self._step_count * self._dt,
            step=self._step_count,
            q=q,
            v=v,
            tau_applied=self._tau.copy(),
            clamped=self._clamped.copy(),
            foot_wrench=wrench,
            ankle_wrench=np.array(ankle),
            foot_position=np.array(foot_pos),
            foot_orientation=np.array(foot_orn),
            foot_tilt=math.acos(cos_tilt),
            contact=foot_contact,
            fallen=fallen,
            push_force=push_force,
            push_link=push_link,
            nonfinite=self._nonfinite.copy(),
        )

    def center_of_mass(self) -> tuple[np.ndarray, np.ndarray]:
        """Whole-robot centre of mass: position (3,) [m] and velocity (3,) [m/s], world."""
        cid, robot = self._client, self._robot
        pos, _ = p.getBasePositionAndOrientation(robot, physicsClientId=cid)
        vel, _ = p.getBaseVelocity(robot, physicsClientId=cid)
        m = self._link_masses
        c = m[0] * np.array(pos)
        cv = m[0] * np.array(vel)
        for k, index in enumerate(list(self._link_index.values())[1:], start=1):
            s = p.getLinkState(
                robot,
                index,
                computeLinkVelocity=True,
                computeForwardKinematics=True,
                physicsClientId=cid,
            )
            c += m[k] * np.array(s[0])
            cv += m[k] * np.array(s[6])
        return c / self._total_mass, cv / self._total_mass

    def close(self) -> None:
        """Disconnect from PyBullet; the simulator is unusable afterwards. Idempotent."""
        if self._client >= 0:
            try:
                p.disconnect(physicsClientId=self._client)
            except p.error:  # already gone (e.g. GUI closed by the user)
                pass
            self._client = -1

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        # Best effort: free the physics server if the owner forgot close().
        try:
            self.close()
        except Exception:
            pass
