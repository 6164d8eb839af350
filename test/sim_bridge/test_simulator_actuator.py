"""The simulator's actuator model: first-order lag and delay on the clamped torque command."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest

from apc_controller.scenario import Scenario
from msg_tools.errors import ConfigError
from msg_tools.paths import share_file
from sim_bridge.simulator import SimConfig, Simulator

DT = 0.001  # [s]
# A joint PD that holds the squat pose (as in test_simulator.py).
KP, KD = 20.0, 0.5


def make_sim(**overrides: object) -> Simulator:
    """A simulator with the paper's defaults, changed by ``overrides``."""
    return Simulator(SimConfig(**overrides))  # type: ignore[arg-type]


@pytest.fixture
def floating() -> Iterator[Simulator]:
    """No ground, no gravity: the torques alone move the leg (a clean input-output test)."""
    sim = make_sim(ground=False, gravity=0.0, actuator_time_constant=0.02)
    yield sim
    sim.close()


def pd_run(sim: Simulator, steps: int, offset: float = 0.3) -> list[np.ndarray]:
    """Hold the squat pose offset by ``offset`` rad with a joint PD; the commands sent."""
    target = np.asarray(sim.config.initial_positions) + offset
    obs = sim.observe()
    commands = []
    for _ in range(steps):
        tau = KP * (target - obs.q) - KD * obs.v
        commands.append(tau)
        obs = sim.step(tau)
    return commands


# -- configuration ----------------------------------------------------------------------------


def test_the_default_is_the_ideal_actuator() -> None:
    config = SimConfig()
    assert config.actuator_time_constant == 0.0 and config.actuator_delay == 0.0
    assert config.ideal_actuators


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("actuator_time_constant", -0.1, "actuator_time_constant=-0.1 must be >= 0.0"),
        ("actuator_time_constant", math.inf, "actuator_time_constant=inf must be"),
        ("actuator_time_constant", 11.0, "actuator_time_constant=11.0 must be .* <= 10.0"),
        ("actuator_delay", -0.001, "actuator_delay=-0.001 must be >= 0.0"),
        ("actuator_delay", 0.0015, "actuator_delay=0.0015 must be a whole number of time_step"),
        ("actuator_delay", "soon", "actuator_delay='soon' must be a number"),
    ],
)
def test_bad_actuator_values_name_field_value_and_bound(field: str, value: object, words: str):
    with pytest.raises(ConfigError, match=words):
        SimConfig(**{field: value})  # type: ignore[arg-type]


def test_the_delay_is_counted_in_whole_steps() -> None:
    assert SimConfig(actuator_delay=0.003).actuator_delay_steps == 3
    assert SimConfig(time_step=0.002, actuator_delay=0.01).actuator_delay_steps == 5


def test_the_motor_scenario_is_the_paper_scenario_with_the_papers_response_time() -> None:
    motor = Scenario.from_file(share_file("config/paper_motor.yaml"))
    paper = Scenario.from_file(share_file("config/paper_squat.yaml"))
    assert motor.sim.actuator_time_constant == 0.1
    assert motor.sim == replace(paper.sim, actuator_time_constant=0.1)
    assert motor.controller == paper.controller
    assert motor.pushes == paper.pushes and motor.duration == paper.duration


# -- the ideal path ---------------------------------------------------------------------------


def test_ideal_actuators_apply_the_clamped_command_untouched(monkeypatch) -> None:
    """T = 0 and no delay: the actuator code is not run and the command is applied bit for
    bit (the path the existing determinism and reference tests were written on)."""

    def never(self: Simulator, command: np.ndarray) -> np.ndarray:
        raise AssertionError("the ideal path must not run the actuator model")

    monkeypatch.setattr(Simulator, "_actuate", never)
    with make_sim() as sim, make_sim(actuator_time_constant=0.0, actuator_delay=0.0) as same:
        obs = sim.observe()
        for k in range(200):
            tau = KP * (np.asarray(sim.config.initial_positions) + 0.3 - obs.q) - KD * obs.v
            tau[k % 5] += 3.0 if k % 7 == 0 else 0.0  # above the limit now and then
            obs, other = sim.step(tau), same.step(tau)
            expected = np.clip(tau, -2.0, 2.0)
            assert obs.tau_applied.tobytes() == expected.tobytes()
            assert obs.q.tobytes() == other.q.tobytes()
            assert obs.foot_wrench.tobytes() == other.foot_wrench.tobytes()


# -- the lag ----------------------------------------------------------------------------------


@pytest.mark.parametrize("time_constant", [0.005, 0.02, 0.1])
def test_the_step_response_is_the_first_order_one(time_constant: float) -> None:
    """A step of the command from 0 to u: the torque applied on step j is the exact mean of
    u (1 - exp(-t/T)) over the step, and follows the continuous curve within discretization."""
    u = 0.7
    with make_sim(ground=False, gravity=0.0, actuator_time_constant=time_constant) as sim:
        sim.step(np.zeros(5))  # steady state at 0
        applied = []
        for _ in range(int(5 * time_constant / DT)):
            applied.append(sim.step([0.0, u, 0.0, 0.0, 0.0]).tau_applied)
    applied = np.array(applied)
    np.testing.assert_array_equal(applied[:, [0, 2, 3, 4]], 0.0)
    t0 = np.arange(len(applied)) * DT  # the step's start, relative to the command's step
    exact_mean = u * (1.0 - time_constant / DT * np.exp(-t0 / time_constant)
                      * (1.0 - math.exp(-DT / time_constant)))  # fmt: skip
    np.testing.assert_allclose(applied[:, 1], exact_mean, rtol=0.0, atol=1e-12)
    # The continuous response at mid-step: the mean differs by O((dt/T)^2).
    continuous = u * (1.0 - np.exp(-(t0 + DT / 2) / time_constant))
    assert np.max(np.abs(applied[:, 1] - continuous)) <= u * (DT / time_constant) ** 2 / 8
    # 63.2 % after T, 99.3 % after 5 T; never above the command.
    k_T = int(round(time_constant / DT))
    assert applied[k_T - 1, 1] == pytest.approx(
        u * (1 - math.exp(-1.0)), abs=u * DT / time_constant
    )
    assert applied[-1, 1] > 0.99 * u and np.all(applied[:, 1] <= u)
    assert np.all(np.diff(applied[:, 1]) > 0.0)


def test_the_actuator_starts_in_steady_state_with_the_first_command() -> None:
    """The robot starts held at rest: the first command is applied at once, lag or not."""
    with make_sim(actuator_time_constant=0.1, actuator_delay=0.005) as sim:
        first = np.array([0.1, -0.4, 0.9, -0.3, 0.05])
        np.testing.assert_array_equal(sim.step(first).tau_applied, first)


def test_tau_applied_is_what_pybullet_applies(floating: Simulator) -> None:
    """An ideal simulator given the lagged sim's ``tau_applied`` moves bit for bit the same."""
    with make_sim(ground=False, gravity=0.0) as ideal:
        obs = floating.observe()
        target = np.asarray(floating.config.initial_positions) + 0.3
        differ = False
        for _ in range(300):
            tau = KP * (target - obs.q) - KD * obs.v
            obs = floating.step(tau)
            twin = ideal.step(obs.tau_applied)
            differ = differ or not np.allclose(obs.tau_applied, tau)
            assert obs.q.tobytes() == twin.q.tobytes() and obs.v.tobytes() == twin.v.tobytes()
        assert differ  # the lag did change the torques


def test_commands_are_clamped_before_the_lag() -> None:
    """The limit is the driver's: ``clamped`` reports the command, the lagged torque rises
    toward the limit and never passes it."""
    with make_sim(ground=False, gravity=0.0, actuator_time_constant=0.01) as sim:
        sim.step(np.zeros(5))
        applied = []
        for _ in range(100):
            obs = sim.step([5.0, -7.0, 0.0, 0.0, 0.0])
            assert obs.clamped[0] and obs.clamped[1] and not obs.clamped[2]
            applied.append(obs.tau_applied[:2])
    applied = np.array(applied)
    assert applied[0, 0] < 0.2 and applied[-1, 0] > 1.99
    assert np.all(np.abs(applied) <= 2.0)


def test_the_lag_slows_the_response_of_the_leg() -> None:
    """Physics: from zero torque, the same PD moves the leg less in its first 20 ms behind a
    50 ms lag."""
    moved = {}
    for time_constant in (0.0, 0.05):
        with make_sim(ground=False, gravity=0.0, actuator_time_constant=time_constant) as sim:
            q0 = sim.step(np.zeros(5)).q
            pd_run(sim, 20)
            moved[time_constant] = float(np.max(np.abs(sim.observe().q - q0)))
    assert 0.0 < moved[0.05] < 0.6 * moved[0.0]


# -- the delay --------------------------------------------------------------------------------


def test_the_delay_applies_each_command_d_steps_later() -> None:
    with make_sim(ground=False, gravity=0.0, actuator_delay=0.003) as sim:
        commands = [np.full(5, 0.01 * (k + 1)) for k in range(10)]
        applied = [sim.step(c).tau_applied for c in commands]
    for k, a in enumerate(applied):
        # The line starts filled with the first command (held before t = 0).
        np.testing.assert_array_equal(a, commands[max(k - 3, 0)])


def test_delay_then_lag() -> None:
    """A step of the command reaches the lag ``d`` steps later, then rises as the lag does."""
    with (
        make_sim(
            ground=False, gravity=0.0, actuator_time_constant=0.01, actuator_delay=0.002
        ) as both,
        make_sim(ground=False, gravity=0.0, actuator_time_constant=0.01) as lag,
    ):
        both.step(np.zeros(5))
        lag.step(np.zeros(5))
        step = np.full(5, 0.5)
        a = [both.step(step).tau_applied for _ in range(30)]
        b = [lag.step(step).tau_applied for _ in range(28)]
    np.testing.assert_array_equal(a[0], 0.0)
    np.testing.assert_array_equal(a[1], 0.0)
    np.testing.assert_allclose(a[2:], b, rtol=0.0, atol=1e-15)


# -- reset and snapshot -----------------------------------------------------------------------


def test_reset_clears_the_actuator_and_runs_repeat_bit_for_bit() -> None:
    with make_sim(actuator_time_constant=0.02, actuator_delay=0.002) as sim:
        first = pd_run(sim, 150)
        q_first = sim.observe().q
        sim.reset()
        second = pd_run(sim, 150)
        assert np.array_equal(first, second) and np.array_equal(q_first, sim.observe().q)


def test_actuator_state_round_trips() -> None:
    """Saved mid-run and restored into a fresh, reset simulator: the next torques are equal."""
    with (
        make_sim(
            ground=False, gravity=0.0, actuator_time_constant=0.02, actuator_delay=0.004
        ) as sim,
        make_sim(
            ground=False, gravity=0.0, actuator_time_constant=0.02, actuator_delay=0.004
        ) as other,
    ):
        for k in range(7):
            sim.step(np.full(5, 0.1 * k))
        state = sim.actuator_state()
        assert state.delay_line.shape == (4, 5) and state.started
        other.reset()
        other.restore_actuator(state)
        for k in range(12):
            command = np.full(5, -0.05 * k)
            a, b = sim.step(command).tau_applied, other.step(command).tau_applied
            assert a.tobytes() == b.tobytes()
    with make_sim(actuator_delay=0.001) as shorter, pytest.raises(ValueError, match="shapes"):
        shorter.restore_actuator(state)
