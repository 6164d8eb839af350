"""One trial of the map: push the robot at the push instant with one force, judge the run.

The squat up to the push is the same for every force and direction, so a
:class:`PushTrialRunner` simulates it once, keeps the state of that instant and starts every
trial from it:

* the physics: saved once with PyBullet's ``saveBullet``; a trial resets the simulator (time 0,
  pushes cleared), restores the state (``restoreState``) and the actuator model's
  (``Simulator.restore_actuator``: delay line and lag, which PyBullet does not hold) and
  schedules the push at the simulator's step 0 (= the absolute push step);
* the controller: copied (:func:`~apc_controller.sweep.snapshot.copy_keeping_views`, sharing
  the model, about 0.5 ms) from the one that ran the squat. A controller that cannot be copied
  (a QP solver warm-started before the push holds a C workspace) is rebuilt instead by
  replaying the recorded pre-push states into a fresh one (exact too, 57 µs per pre-push step).

The controller is given the absolute time, and the trial runs through
:func:`apc_controller.loop.closed_loop` (the one closed loop) only from the push on, stopping as
soon as the tilt or touch check has failed. A trial equals the whole run from t = 0 with
:func:`~apc_controller.loop.run_offline` bit for bit (tested for every variant), and its log
covers the run from t = 0 (pre-push rows shared).
"""

from __future__ import annotations

import math
import shutil
import tempfile
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from apc_controller.capture_point import DEFAULT_PUSH_DURATION
from apc_controller.controller import ApcController, RobotState
from apc_controller.controller_config import ControllerConfig
from apc_controller.loop import OfflineLog, closed_loop
from apc_controller.survival import SurvivalConfig, SurvivalVerdict, survives
from apc_controller.sweep.snapshot import copy_keeping_views
from msg_tools.errors import ApcError, ConfigError
from sim_bridge.push import Push
from sim_bridge.pybullet_quiet import p
from sim_bridge.simulator import Observation, SimConfig, Simulator

__all__ = ["PushTrialRunner", "TrialSetup", "force_vector"]


def force_vector(angle_deg: float, magnitude: float) -> tuple[float, float, float]:
    """Horizontal force (3,) [N] of ``magnitude`` along ``angle_deg`` from +x towards +y."""
    a = math.radians(angle_deg)
    return (magnitude * math.cos(a), magnitude * math.sin(a), 0.0)


@dataclass(frozen=True)
class TrialSetup:
    """What a runner is built from: one controller pushed at one phase (hashable: workers keep
    a runner per setup).

    Attributes:
        sim: simulator settings.
        controller: controller settings (the variant applied).
        push_time: push start [s] (rounded to the step).
        survival: survival thresholds (the recovery time sets the trial length).
        push_link: the pushed link.
        push_offset: application point in the link frame [m].
        push_duration: [s].
    """

    sim: SimConfig
    controller: ControllerConfig
    push_time: float
    survival: SurvivalConfig
    push_link: str = "trunk"
    push_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    push_duration: float = DEFAULT_PUSH_DURATION

    def runner(self) -> PushTrialRunner:
        """A runner of this setup (simulates the squat up to the push)."""
        return PushTrialRunner(
            self.sim, self.controller, self.push_time, self.survival, self.push_link,
            self.push_offset, self.push_duration,
        )  # fmt: skip


class PushTrialRunner:
    """Pushes of one controller at one phase, each from the same pre-push state.

    Args:
        sim_config: simulator settings.
        controller_config: controller settings.
        push_time: push start [s] (rounded to the step).
        survival: survival thresholds (the recovery time sets the trial length).
        push_link, push_offset, push_duration: the push besides its force.

    Attributes:
        controller_restore: ``copy`` or ``replay``, how trials get the pre-push controller.
        trials: trials run so far.

    Raises:
        ConfigError: mismatched joints, a push time before the first step.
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
    ) -> None:
        if tuple(sim_config.joint_names) != controller_config.joints:
            raise ConfigError(
                f"sim joint_names {list(sim_config.joint_names)} must equal controller joints "
                f"{list(controller_config.joints)}"
            )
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
        # The saved state is a file: removed on close, at garbage collection or at exit.
        self._dir = Path(tempfile.mkdtemp(prefix="apc_sweep_"))
        self._cleanup = weakref.finalize(self, shutil.rmtree, str(self._dir), True)
        self._state_file = str(self._dir / "prepush.bullet")
        self._sim: Simulator | None = Simulator(sim_config)
        try:
            self._controller = ApcController(controller_config)
            self._pre_states: list[RobotState] = []
            pre, _ = closed_loop(
                self._sim, self._controller, self._sim.reset(), self.push_step,
                states=self._pre_states,
            )  # fmt: skip
            self._pre_arrays = pre
            p.saveBullet(self._state_file, physicsClientId=self._sim.client_id)
            # PyBullet's state does not hold the actuator model's (delay line, lag).
            self._actuator = self._sim.actuator_state()
            try:
                self._copy_controller()
                self.controller_restore = "copy"
                self._pre_states = []  # only a replay needs them
            except TypeError:
                self.controller_restore = "replay"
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
            ApcError: the runner is closed.
        """
        sim = self._sim
        if sim is None:
            raise ApcError("this PushTrialRunner is closed")
        sim.reset()
        p.restoreState(fileName=self._state_file, physicsClientId=sim.client_id)
        sim.restore_actuator(self._actuator)
        sim.add_push(
            Push(self.push_link, tuple(force), self.push_offset, 0.0, self.push_duration)
        )
        controller = self._pre_push_controller()
        post, _ = closed_loop(
            sim, controller, sim.observe(), self.trial_steps(), self.push_step,
            self._stop(early_stop),
        )  # fmt: skip
        self.trials += 1
        joined = {k: np.concatenate([self._pre_arrays[k], post[k]]) for k in post}
        log = OfflineLog(
            mode=self.controller_config.mode, dt=self.dt, counters=controller.counters, **joined
        )
        return survives(log, self.push(force), self.survival), log

    def _copy_controller(self) -> ApcController:
        return copy_keeping_views(self._controller, shared=(self._controller.model,))

    def _pre_push_controller(self) -> ApcController:
        """A controller holding what the squat's controller held at the push instant."""
        if self.controller_restore == "copy":
            return self._copy_controller()
        controller = ApcController(self.controller_config, self._controller.model)
        for state in self._pre_states:
            controller.step(state)
        return controller

    def _stop(self, early_stop: bool) -> Callable[[Observation], bool] | None:
        if not early_stop:
            return None
        clearly_failed = self.survival.clearly_failed
        return lambda o: clearly_failed(o.foot_tilt, o.fallen)

    def close(self) -> None:
        """Free the simulator and the saved state. Idempotent."""
        if self._sim is not None:
            self._sim.close()
            self._sim = None
        self._cleanup()

    def __enter__(self) -> PushTrialRunner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
