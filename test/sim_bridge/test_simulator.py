"""The PyBullet simulator core asserts physics: weight, CoP, impulse, sensor conventions."""

from __future__ import annotations

import math
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pybullet as p
import pytest
import yaml

from msg_tools.errors import ConfigError
from sim_bridge.push import Push, PushRejectedError
from sim_bridge.simulator import Observation, SimConfig, Simulator

REPO = Path(__file__).resolve().parents[2]
G = 9.81
TOTAL_MASS = 3.0036  # [kg] Table 1
FOOT_MASS = 0.656  # [kg]
FOOT_COM_IN_SOLE = np.array([0.025, 0.0, 0.02])  # [m] foot inertial origin in the URDF
ANKLE_HEIGHT = 0.04  # [m]
# A joint PD that holds the squat pose (no gravity compensation: the small offset is harmless).
KP, KD = 20.0, 0.5


def make_sim(**overrides: object) -> Simulator:
    """A simulator with the paper's defaults, changed by ``overrides``."""
    return Simulator(SimConfig(**overrides))  # type: ignore[arg-type]


@pytest.fixture
def sim() -> Iterator[Simulator]:
    simulator = make_sim()
    yield simulator
    simulator.close()


def pd_torque(sim: Simulator, obs: Observation, q_ref: np.ndarray | None = None) -> np.ndarray:
    """Joint PD toward ``q_ref`` (default: the initial pose) [N·m]."""
    target = np.asarray(sim.config.initial_positions) if q_ref is None else q_ref
    return KP * (target - obs.q) - KD * obs.v


def stand(sim: Simulator, steps: int, q_ref: np.ndarray | None = None) -> Observation:
    """Run the PD for ``steps`` steps from the current state; the last observation."""
    obs = sim.observe()
    for _ in range(steps):
        obs = sim.step(pd_torque(sim, obs, q_ref))
    return obs


def rotation(quaternion: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix of an xyzw quaternion."""
    return np.array(p.getMatrixFromQuaternion(quaternion)).reshape(3, 3)


# -- configuration ----------------------------------------------------------------------------


def test_defaults_are_the_papers_and_the_yaml_matches() -> None:
    config = SimConfig()
    assert config.joint_names == ("ankle_roll", "ankle_pitch", "knee", "hip_pitch", "hip_roll")
    assert config.initial_positions == (0.0, 0.2, -0.4, 0.2, 0.0)
    assert config.time_step == 0.001
    params = yaml.safe_load((REPO / "config/sim.yaml").read_text())["sim"]["ros__parameters"]
    assert SimConfig.from_params(params) == config


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("time_step", 0.0, "time_step=0.0 must be > 0"),
        ("time_step", 0.1, "time_step=0.1 must be"),
        ("gravity", -1.0, "gravity=-1.0 must be >= 0"),
        ("lateral_friction", math.nan, "lateral_friction=nan"),
        ("fall_tilt_deg", 0.0, "fall_tilt_deg=0.0 must be > 0"),
        ("max_push_force", -2.0, "max_push_force=-2.0"),
        ("initial_positions", (0.0, 0.2), "initial_positions has 2 values"),
        ("joint_names", ("knee", "knee"), "duplicates"),
        ("urdf_path", "/nonexistent.urdf", "urdf_path='/nonexistent.urdf'"),
    ],
)
def test_bad_config_values_name_field_value_and_bound(field: str, value: object, words: str):
    with pytest.raises(ConfigError, match=words.replace("(", r"\(").replace(")", r"\)")):
        SimConfig(**{field: value})  # type: ignore[arg-type]


def test_from_params_rejects_unknown_keys_with_the_valid_ones() -> None:
    with pytest.raises(ConfigError, match="timestep.*valid: .*time_step"):
        SimConfig.from_params({"timestep": 0.001})


def test_urdf_mismatch_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="'elbow' is not in the model"):
        make_sim(joint_names=("ankle_roll", "elbow"), initial_positions=(0.0, 0.0))
    with pytest.raises(ConfigError, match="knee=0.5 rad must be within"):
        make_sim(initial_positions=(0.0, 0.2, 0.5, 0.2, 0.0))


def test_model_facts_come_from_the_urdf(sim: Simulator) -> None:
    assert sim.total_mass == pytest.approx(TOTAL_MASS)
    assert sim.link_names[0] == "foot"
    assert set(sim.link_names) >= {"foot", "shank", "thigh", "waist", "trunk"}
    np.testing.assert_array_equal(sim.effort_limits, [2.0] * 5)
    assert sim.dt == 0.001


# -- initial state and reset ------------------------------------------------------------------


def test_starts_at_rest_with_the_sole_on_the_ground(sim: Simulator) -> None:
    obs = sim.observe()
    assert obs.time == 0.0 and obs.step == 0
    np.testing.assert_allclose(obs.q, sim.config.initial_positions, atol=1e-12)
    np.testing.assert_array_equal(obs.v, np.zeros(5))
    np.testing.assert_allclose(obs.foot_position, np.zeros(3), atol=1e-12)
    np.testing.assert_allclose(obs.foot_orientation, [0, 0, 0, 1], atol=1e-12)
    assert obs.contact and not obs.fallen
    # No step simulated yet: the reaction that holds the pose at rest, the weight under the COM.
    fx, fy, fz, mx, my, mz = obs.foot_wrench
    assert fz == pytest.approx(TOTAL_MASS * G, rel=1e-6)
    assert (fx, fy, mz) == (0.0, 0.0, 0.0)
    com, _ = sim.center_of_mass()
    np.testing.assert_allclose(obs.zmp_in_sole, com[:2], atol=0.002)
    assert sim.reset().foot_wrench == pytest.approx(obs.foot_wrench)
    # Sole exactly on the ground: the first steps barely move the foot.
    obs = stand(sim, 50)
    assert obs.contact
    assert abs(obs.foot_position[2]) < 1e-4


def test_reset_restores_pose_time_and_clears_pushes(sim: Simulator) -> None:
    first = [stand(sim, 1).q for _ in range(200)]
    sim.add_push(Push("trunk", (2.0, 0.0, 0.0), start=sim.time, duration=0.5))
    stand(sim, 100)
    obs = sim.reset()
    assert (obs.time, obs.step, sim.time, sim.step_count) == (0.0, 0, 0.0, 0)
    np.testing.assert_allclose(obs.q, sim.config.initial_positions, atol=1e-12)
    np.testing.assert_array_equal(obs.v, np.zeros(5))
    np.testing.assert_allclose(obs.foot_position, np.zeros(3), atol=1e-12)
    assert sim.pushes == () and obs.push_link == ""
    # A reset world is a fresh world: the same inputs give the same trajectory, bit for bit.
    again = [stand(sim, 1).q for _ in range(200)]
    np.testing.assert_array_equal(np.array(first), np.array(again))


def test_reset_to_another_pose(sim: Simulator) -> None:
    q0 = np.array([0.0, 0.1, -0.2, 0.1, 0.0])
    obs = sim.reset(q0)
    np.testing.assert_allclose(obs.q, q0, atol=1e-12)
    with pytest.raises(ConfigError, match="q0"):
        sim.reset([0.0, 0.1])


# -- physics ----------------------------------------------------------------------------------


def test_uncontrolled_the_leg_collapses_and_falls(sim: Simulator) -> None:
    obs = sim.observe()
    for _ in range(2000):
        obs = sim.step(np.zeros(5))
        if obs.fallen:
            break
    assert obs.fallen, "zero torque for 2 s should let the leg fall"
    assert obs.time < 2.0


def test_a_big_sideways_shove_tips_the_foot_over() -> None:
    sim = make_sim(fall_tilt_deg=15.0)
    stand(sim, 300)
    sim.add_push(Push("trunk", (0.0, 40.0, 0.0), start=sim.time, duration=0.1))
    tilts = []
    fallen = False
    for _ in range(1000):
        obs = stand(sim, 1)
        tilts.append(obs.foot_tilt)
        fallen = fallen or obs.fallen
    sim.close()
    assert fallen
    assert max(tilts) > math.radians(15.0)


def test_standing_the_ground_carries_the_weight_at_the_com_projection(sim: Simulator) -> None:
    obs = stand(sim, 1500)
    assert obs.contact and not obs.fallen
    assert np.abs(obs.v).max() < 1e-3, "should be at rest"
    fx, fy, fz, mx, my, mz = obs.foot_wrench
    assert fz == pytest.approx(TOTAL_MASS * G, rel=0.01)
    assert abs(fx) < 0.01 * fz and abs(fy) < 0.01 * fz
    com, _ = sim.center_of_mass()
    # Sole frame = world at rest (checked above): the CoP must be under the COM.
    assert np.linalg.norm(obs.foot_position) < 1e-3
    cop = np.array([-my / fz, mx / fz])
    np.testing.assert_allclose(cop + obs.foot_position[:2], com[:2], atol=0.002)
    np.testing.assert_allclose(obs.zmp_in_sole, cop)


def test_a_steady_push_is_cancelled_by_the_friction_force(sim: Simulator) -> None:
    # Friction sign check: with the foot stuck, the horizontal reaction balances the push once
    # the sway (lightly damped by the PD, about 2 Hz) has died out.
    stand(sim, 300)
    sim.add_push(Push("trunk", (1.0, -0.5, 0.0), start=sim.time, duration=4.0))
    wrenches = np.array([stand(sim, 1).foot_wrench for _ in range(3500)])
    fx, fy = wrenches[-500:, 0].mean(), wrenches[-500:, 1].mean()
    assert fx == pytest.approx(-1.0, abs=0.02)
    assert fy == pytest.approx(0.5, abs=0.02)
    assert wrenches[-1, 2] == pytest.approx(TOTAL_MASS * G, rel=0.01)


def test_ground_reaction_push_and_weight_account_for_the_momentum(sim: Simulator) -> None:
    # Newton on the whole robot, through a push and the sway it starts:
    # sum_k (ground reaction + push + weight) dt = change of linear momentum.
    stand(sim, 300)
    sim.add_push(Push("trunk", (2.0, 1.0, 0.0), start=sim.time, duration=0.125))
    _, v0 = sim.center_of_mass()
    obs = sim.observe()
    impulse = np.zeros(3)
    for _ in range(400):
        push = obs.push_force  # acts during the coming step
        obs = sim.step(pd_torque(sim, obs))
        ground = rotation(obs.foot_orientation) @ obs.foot_wrench[:3]  # over that same step
        impulse += (ground + push + np.array([0.0, 0.0, -TOTAL_MASS * G])) * sim.dt
    _, v1 = sim.center_of_mass()
    np.testing.assert_allclose(impulse, TOTAL_MASS * (v1 - v0), atol=0.02 * 0.25)


@pytest.mark.parametrize(
    ("link", "force"),
    [
        ("trunk", (2.0, 0.0, 0.0)),  # the paper's point A
        ("waist", (0.0, 2.0, 0.0)),  # the paper's point B
        ("trunk", (2.0, -1.0, 0.5)),
        ("foot", (0.0, 1.0, 1.0)),  # the base link: its pose is converted from the COM
    ],
    ids=["A_x", "B_y", "A_xyz", "foot"],
)
def test_a_push_changes_the_momentum_by_its_impulse(
    link: str, force: tuple[float, float, float]
) -> None:
    # Floating robot, no gravity, no ground (config ground=False): only the push is external.
    # The PD holding the pose is internal; it keeps the links from spinning, which makes
    # PyBullet's integrator trade a little momentum between axes (about 0.5 % free, 0.15 % held).
    sim = make_sim(gravity=0.0, ground=False)
    push = Push(link, force, start=0.010, duration=0.125)  # the paper's 0.125 s
    sim.add_push(push)
    _, v_before = sim.center_of_mass()
    stand(sim, push.end_step(sim.dt) + 5)
    _, v_after = sim.center_of_mass()
    sim.close()
    delta_momentum = TOTAL_MASS * (v_after - v_before)
    impulse = np.array(push.impulse(sim.dt))
    assert np.linalg.norm(delta_momentum - impulse) <= 0.02 * np.linalg.norm(impulse)


def test_a_push_at_an_offset_adds_the_moment_of_the_impulse() -> None:
    # Floating and free of gravity: the angular momentum about the COM changes by r x J.
    sim = make_sim(gravity=0.0, ground=False)
    com0, _ = sim.center_of_mass()
    waist, _ = sim.link_pose("waist")
    offset = np.array([0.0, 0.0, 0.05])
    sim.add_push(Push("waist", (0.0, 3.0, 0.0), offset=tuple(offset), start=0.0, duration=0.002))
    sim.step(np.zeros(5))
    sim.step(np.zeros(5))
    # Angular momentum about the (moving) COM from link velocities (PyBullet's link states).
    cid, body = sim.client_id, sim.robot_id
    com, vcom = sim.center_of_mass()
    L = np.zeros(3)
    for index in range(-1, p.getNumJoints(body, physicsClientId=cid)):
        mass, _, inertia_diag = p.getDynamicsInfo(body, index, physicsClientId=cid)[:3]
        if index < 0:
            pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=cid)
            vel, omega = p.getBaseVelocity(body, physicsClientId=cid)
        else:
            s = p.getLinkState(body, index, computeLinkVelocity=True, physicsClientId=cid)
            pos, orn, vel, omega = s[0], s[1], s[6], s[7]
        R = rotation(np.array(orn))
        I_world = R @ np.diag(inertia_diag) @ R.T
        r = np.array(pos) - com
        L += I_world @ np.array(omega) + mass * np.cross(r, np.array(vel) - vcom)
    sim.close()
    J = np.array([0.0, 3.0 * 0.002, 0.0])
    expected = np.cross(waist + offset - com0, J)
    np.testing.assert_allclose(L, expected, rtol=0.05, atol=2e-6)


def test_ankle_sensor_is_the_wrench_of_the_foot_on_the_leg() -> None:
    # A pose with ankle roll, so that sensor axes (ankle_link) differ from sole axes.
    q0 = np.array([0.06, 0.2, -0.4, 0.2, -0.06])
    sim = make_sim(initial_positions=tuple(q0))
    obs = stand(sim, 1500)
    assert np.abs(obs.v).max() < 1e-3
    ankle_pos, ankle_orn = sim.link_pose("ankle_link")
    assert ankle_pos[2] == pytest.approx(ANKLE_HEIGHT, abs=1e-3)
    R_ankle, R_sole = rotation(ankle_orn), rotation(obs.foot_orientation)
    force_on_leg = R_ankle @ obs.ankle_wrench[:3]  # world axes
    moment_on_leg = R_ankle @ obs.ankle_wrench[3:]  # about the ankle
    # Sign: at rest the foot pushes the leg up with the weight of everything above it.
    assert force_on_leg[2] == pytest.approx((TOTAL_MASS - FOOT_MASS) * G, rel=0.01)
    # Foot at rest: ground reaction = force on leg minus the foot's weight; moments to the sole.
    sole = obs.foot_position
    foot_weight = np.array([0.0, 0.0, -FOOT_MASS * G])
    foot_com = sole + R_sole @ FOOT_COM_IN_SOLE
    ground_force = force_on_leg - foot_weight
    moment_at_sole = moment_on_leg + np.cross(ankle_pos - sole, force_on_leg)
    ground_moment = moment_at_sole - np.cross(foot_com - sole, foot_weight)
    derived = np.concatenate([R_sole.T @ ground_force, R_sole.T @ ground_moment])
    measured = obs.foot_wrench
    sim.close()
    np.testing.assert_allclose(derived[:3], measured[:3], rtol=0.01, atol=0.01 * measured[2])
    cop_derived = np.array([-derived[4], derived[3]]) / derived[2]
    cop_measured = np.array([-measured[4], measured[3]]) / measured[2]
    np.testing.assert_allclose(cop_derived, cop_measured, atol=0.001)
    # The roll axis carries the commanded ankle-roll torque.
    assert obs.ankle_wrench[3] == pytest.approx(obs.tau_applied[0], abs=1e-3)


# -- torques ----------------------------------------------------------------------------------


def test_clamping_is_reported_and_applied(sim: Simulator) -> None:
    obs = sim.step([5.0, -5.0, 0.5, -2.0, 2.0])
    np.testing.assert_array_equal(obs.clamped, [True, True, False, False, False])
    np.testing.assert_array_equal(obs.tau_applied, [2.0, -2.0, 0.5, -2.0, 2.0])
    assert sim.clamp_count == 1
    obs = sim.step(np.zeros(5))
    assert not obs.clamped.any()


def test_non_finite_torques_are_zeroed_not_raised(sim: Simulator) -> None:
    obs = sim.step([math.nan, math.inf, -math.inf, 0.3, 0.0])
    np.testing.assert_array_equal(obs.nonfinite, [True, True, True, False, False])
    np.testing.assert_array_equal(obs.tau_applied, [0.0, 0.0, 0.0, 0.3, 0.0])
    assert not obs.clamped.any()
    assert np.isfinite(obs.q).all() and np.isfinite(obs.foot_wrench).all()
    assert sim.nonfinite_count == 1


def test_wrong_torque_length_is_a_programming_error(sim: Simulator) -> None:
    with pytest.raises(ValueError, match="expected 5"):
        sim.step([0.0, 0.0])


# -- pushes -----------------------------------------------------------------------------------


def test_push_force_is_observed_on_exactly_the_window_steps(sim: Simulator) -> None:
    sim.add_push(Push("trunk", (2.0, 0.0, 0.0), start=0.050, duration=0.0125))
    sim.add_push(Push("waist", (0.0, 1.0, 0.0), start=0.060, duration=0.010))
    seen: dict[int, tuple[str, tuple[float, ...]]] = {}
    obs = sim.observe()
    for _ in range(100):
        if obs.push_link:
            seen[obs.step] = (obs.push_link, tuple(obs.push_force))
        obs = sim.step(pd_torque(sim, obs))
    assert sorted(seen) == list(range(50, 70))
    assert seen[50] == ("trunk", (2.0, 0.0, 0.0))
    assert seen[61] == ("trunk,waist", (2.0, 1.0, 0.0))
    assert seen[62] == ("waist", (0.0, 1.0, 0.0))
    assert seen[69] == ("waist", (0.0, 1.0, 0.0))


def test_push_moves_the_robot_only_inside_its_window() -> None:
    # Two floating twins, one pushed over steps [5, 8): velocities differ from step 6 on.
    quiet, pushed = (make_sim(gravity=0.0, ground=False) for _ in range(2))
    pushed.add_push(Push("trunk", (1.0, 0.0, 0.0), start=0.005, duration=0.003))
    speeds = []
    for _ in range(12):
        quiet.step(np.zeros(5))
        pushed.step(np.zeros(5))
        speeds.append(pushed.center_of_mass()[1][0] - quiet.center_of_mass()[1][0])
    quiet.close()
    pushed.close()
    # speeds[k] is after step k: zero before step 5, growing over 5..7, constant after.
    assert speeds[:5] == [0.0] * 5
    assert 0 < speeds[5] < speeds[6] < speeds[7]
    assert speeds[7] == pytest.approx(0.003 / TOTAL_MASS, rel=1e-3)
    assert speeds[11] == pytest.approx(speeds[7], rel=1e-6)


def test_bad_pushes_are_refused(sim: Simulator) -> None:
    with pytest.raises(PushRejectedError, match="unknown link"):
        sim.add_push(Push("torso", (1.0, 0.0, 0.0), start=0.1))
    with pytest.raises(PushRejectedError, match="max_force"):
        sim.add_push(Push("trunk", (100.0, 0.0, 0.0), start=0.1))
    stand(sim, 20)
    with pytest.raises(PushRejectedError, match="past"):
        sim.add_push(Push("trunk", (1.0, 0.0, 0.0), start=0.010))
    sim.add_push(Push("trunk", (1.0, 0.0, 0.0), start=sim.time))  # starts on the next step
    assert sim.active_pushes[0][0] == "trunk"


def test_cancel_ends_a_running_push_now(sim: Simulator) -> None:
    sim.add_push(Push("trunk", (1.0, 0.0, 0.0), start=0.0, duration=1.0))
    sim.add_push(Push("waist", (1.0, 0.0, 0.0), start=0.5, duration=0.1))
    assert stand(sim, 10).push_link == "trunk"
    sim.cancel_pushes()
    assert sim.observe().push_link == ""
    assert sim.active_pushes == ()
    assert [push.link for push in sim.pushes] == ["trunk"]
    assert all(stand(sim, 1).push_link == "" for _ in range(600))


# -- several simulators -----------------------------------------------------------------------


def test_two_instances_do_not_interfere() -> None:
    alone = make_sim()
    reference = [stand(alone, 1).q for _ in range(300)]
    alone.close()
    a, b = make_sim(), make_sim(gravity=3.0)
    b.add_push(Push("trunk", (0.0, 5.0, 0.0), start=0.0, duration=0.2))
    together = []
    for _ in range(300):
        together.append(stand(a, 1).q)
        b.step([1.0, -1.0, 1.0, -1.0, 1.0])
    assert a.client_id != b.client_id
    a.close()
    b.close()
    np.testing.assert_array_equal(np.array(reference), np.array(together))


def test_close_is_idempotent() -> None:
    sim = make_sim()
    sim.close()
    sim.close()


def test_observe_repeats_the_last_step_without_stepping(sim: Simulator) -> None:
    stepped = stand(sim, 100)
    again = sim.observe()
    assert again.step == stepped.step == sim.step_count == 100
    assert again.time == pytest.approx(0.1)
    for name in ("q", "v", "tau_applied", "foot_wrench", "ankle_wrench", "foot_position"):
        np.testing.assert_array_equal(getattr(again, name), getattr(stepped, name))


def test_link_pose_of_the_base_is_the_sole_frame(sim: Simulator) -> None:
    obs = stand(sim, 50)
    pos, orn = sim.link_pose("foot")
    np.testing.assert_allclose(pos, obs.foot_position, atol=1e-12)
    np.testing.assert_allclose(orn, obs.foot_orientation, atol=1e-12)
    trunk, _ = sim.link_pose("trunk")
    assert 0.30 < trunk[2] < 0.34  # 0.04 + 2 * 0.12 cos(0.2) + 0.06 [m]


def test_a_step_is_cheap(sim: Simulator) -> None:
    # Budget 1 ms per step at 1 kHz real time; measured about 55 µs (median) on 2 cores.
    obs = sim.observe()
    times = []
    for _ in range(500):
        tau = pd_torque(sim, obs)
        start = time.perf_counter()
        obs = sim.step(tau)
        times.append(time.perf_counter() - start)
    assert float(np.median(times)) < 500e-6


def test_the_core_imports_without_rclpy() -> None:
    code = (
        "import sys, sim_bridge.simulator, sim_bridge.push; "
        "assert 'rclpy' not in sys.modules, 'rclpy imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO, capture_output=True)
