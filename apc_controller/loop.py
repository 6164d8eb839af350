"""Headless closed loop: Simulator + ApcController in one process, no ROS.

Each step k: observation k (state at ``t_k``) -> ``controller.step`` -> torques applied, with the
pushes active on step k, from ``t_k`` to ``t_{k+1}``. Row k of the log holds observation k, the
command answering it and the push of step k. The measured ZMP of row k comes from the contact
forces of step k-1 (what the simulator reports at ``t_k``); the model ZMP of row k predicts
step k: compare ``zmp_model[k]`` with ``zmp_measured[k + 1]`` (:meth:`OfflineLog.zmp_pairs`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from apc_controller.controller import ApcController, ControllerCounters, RobotState
from apc_controller.controller_config import ControllerConfig
from apc_controller.scenario import Scenario
from msg_tools.errors import ConfigError
from msg_tools.geometry import zmp_from_wrench
from sim_bridge.push import Push
from sim_bridge.simulator import Observation, SimConfig, Simulator

__all__ = ["ROW_FIELDS", "OfflineLog", "closed_loop", "logged_zmp", "run_offline", "run_scenario"]


@dataclass
class OfflineLog:
    """Per-step arrays of one offline run (N steps, n joints).

    Attributes:
        mode: controller mode of the run.
        dt: step [s].
        t: (N,) [s].
        q, v: (N, n) joint positions [rad] and velocities [rad/s] observed.
        q_ref: (N, n) reference [rad].
        tau: (N, n) commanded torques [N·m] (within the controller's limits).
        zmp_measured: (N, 2) [m] from the configured source (NaN without contact).
        zmp_model: (N, 2) [m] model ZMP of the command.
        active: (N,) bool, projection active.
        saturated: (N, n) bool.
        status: (N,) str, the command's status.
        foot_tilt: (N,) [rad] sole tilt observed.
        fallen: (N,) bool, as the simulator reports it.
        push_force: (N, 3) [N] world, the push applied during the step.
        zmp_contact: (N, 2) [m] ZMP from the contact forces (whatever ``zmp_source`` is).
        step_time: (N,) [s] wall time of ``controller.step``.
        counters: the controller's counters at the end.
    """

    mode: str
    dt: float
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    q_ref: np.ndarray
    tau: np.ndarray
    zmp_measured: np.ndarray
    zmp_model: np.ndarray
    active: np.ndarray
    saturated: np.ndarray
    status: np.ndarray
    foot_tilt: np.ndarray
    fallen: np.ndarray
    push_force: np.ndarray
    zmp_contact: np.ndarray
    step_time: np.ndarray
    counters: ControllerCounters = field(default_factory=ControllerCounters)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def tracking_error(self) -> np.ndarray:
        """|q - q_ref| (N, n) [rad]."""
        return np.abs(self.q - self.q_ref)

    def max_tilt(self) -> float:
        """Largest foot tilt of the run [rad]."""
        return float(np.max(self.foot_tilt)) if len(self) else 0.0

    def ever_fallen(self) -> bool:
        return bool(np.any(self.fallen))

    def zmp_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """(zmp_model[k], zmp_contact[k + 1]): the prediction of step k and its measurement."""
        return self.zmp_model[:-1], self.zmp_contact[1:]


def logged_zmp(wrench: np.ndarray, min_fz: float) -> tuple[float, float]:
    """ZMP (x, y) [m] of a sole wrench as the logs keep it: NaN below ``min_fz`` [N] (or for a
    wrench that is not finite)."""
    zmp = zmp_from_wrench(wrench, min_fz)
    return (np.nan, np.nan) if zmp is None else (float(zmp[0]), float(zmp[1]))


ROW_FIELDS = (
    "t", "q", "v", "q_ref", "tau", "zmp_measured", "zmp_model", "active", "saturated",
    "status", "foot_tilt", "fallen", "push_force", "zmp_contact", "step_time",
)  # fmt: skip
"""The per-step arrays of an :class:`OfflineLog`, in the order :func:`closed_loop` fills them."""


def closed_loop(
    sim: Simulator,
    controller: ApcController,
    obs: Observation,
    steps: int,
    first_step: int = 0,
    stop: Callable[[Observation], bool] | None = None,
    states: list[RobotState] | None = None,
) -> tuple[dict[str, np.ndarray], Observation]:
    """The closed loop itself: ``steps`` rows from observation ``obs``.

    Row j gives the controller the state of ``obs`` at time ``(first_step + j) * dt`` (bit-equal
    to ``obs.time`` of a run from step 0, whatever step the simulator counts from), records
    observation and command, then steps the simulator with the command's torques.

    Args:
        sim: the simulator, at the state of ``obs``.
        controller: the controller, holding what it held when ``obs`` was observed.
        obs: the current observation.
        steps: rows to run (at most).
        first_step: absolute step number of ``obs`` (sets the time the controller is given).
        stop: called with each row's observation after it is recorded; True ends the run
            there (that row is the last, the simulator is not stepped again).
        states: if given, each state the controller is given is appended to it.

    Returns:
        (the rows run, name -> array of :data:`ROW_FIELDS`; the observation after the last
        simulator step).
    """
    dt = sim.dt
    n = len(controller.config.joints)
    t = np.zeros(steps)
    q, v, q_ref, tau = (np.zeros((steps, n)) for _ in range(4))
    zmp_measured, zmp_model, zmp_contact = (np.zeros((steps, 2)) for _ in range(3))
    active = np.zeros(steps, dtype=bool)
    saturated = np.zeros((steps, n), dtype=bool)
    status = np.empty(steps, dtype=object)
    foot_tilt = np.zeros(steps)
    fallen = np.zeros(steps, dtype=bool)
    push_force = np.zeros((steps, 3))
    step_time = np.zeros(steps)
    min_fz = controller.config.min_normal_force
    clock = time.perf_counter
    count = 0
    for j in range(steps):
        t_k = (first_step + j) * dt
        state = RobotState(t_k, obs.q, obs.v, obs.foot_wrench, obs.ankle_wrench,
                           obs.foot_position, obs.foot_orientation)
        if states is not None:
            states.append(state)
        t0 = clock()
        cmd = controller.step(state)
        step_time[j] = clock() - t0
        t[j] = t_k
        q[j], v[j], q_ref[j], tau[j] = obs.q, obs.v, cmd.q_ref, cmd.tau
        zmp_measured[j], zmp_model[j] = cmd.zmp_measured, cmd.zmp_model
        zmp_contact[j] = logged_zmp(obs.foot_wrench, min_fz)
        active[j], saturated[j], status[j] = cmd.projection_active, cmd.saturated, cmd.status
        foot_tilt[j], fallen[j], push_force[j] = obs.foot_tilt, obs.fallen, obs.push_force
        count = j + 1
        if stop is not None and stop(obs):
            break
        obs = sim.step(cmd.tau)
    rows = {
        "t": t, "q": q, "v": v, "q_ref": q_ref, "tau": tau, "zmp_measured": zmp_measured,
        "zmp_model": zmp_model, "active": active, "saturated": saturated, "status": status,
        "foot_tilt": foot_tilt, "fallen": fallen, "push_force": push_force,
        "zmp_contact": zmp_contact, "step_time": step_time,
    }  # fmt: skip
    return {name: rows[name][:count] for name in ROW_FIELDS}, obs


def run_offline(
    sim_config: SimConfig,
    controller_config: ControllerConfig,
    pushes: Iterable[Push] = (),
    duration: float = 10.0,
    stop_on_fall: bool = False,
) -> OfflineLog:
    """Run controller and simulator together for ``duration`` [s] of sim time.

    Args:
        sim_config: simulator settings (its ``joint_names`` must be the controller's joints).
        controller_config: controller settings (mode included).
        pushes: timed pushes (sim time), scheduled before the first step.
        duration: sim time [s]; ``round(duration / dt)`` steps.
        stop_on_fall: end the run at the first step the simulator reports ``fallen``.

    Returns:
        The per-step log.

    Raises:
        ConfigError: joints differ between the configs.
        PushRejectedError: a push the simulator refuses.
    """
    if tuple(sim_config.joint_names) != controller_config.joints:
        raise ConfigError(
            f"sim joint_names {list(sim_config.joint_names)} must equal controller joints "
            f"{list(controller_config.joints)}"
        )
    controller = ApcController(controller_config)
    with Simulator(sim_config) as sim:
        obs = sim.reset()
        for push in pushes:
            sim.add_push(push)
        steps = int(round(duration / sim.dt))
        stop = _fallen if stop_on_fall else None
        rows, _ = closed_loop(sim, controller, obs, steps, stop=stop)
    return OfflineLog(
        mode=controller_config.mode,
        dt=sim_config.time_step,
        counters=controller.counters,
        **rows,
    )


def _fallen(obs: Observation) -> bool:
    return bool(obs.fallen)


def run_scenario(
    scenario: Scenario, mode: str | None = None, duration: float | None = None
) -> OfflineLog:
    """:func:`run_offline` of a scenario, optionally with another mode or duration."""
    config = scenario.controller
    if mode is not None and mode != config.mode:
        config = replace(config, mode=mode)
    return run_offline(
        scenario.sim, config, scenario.pushes, scenario.duration if duration is None else duration
    )
