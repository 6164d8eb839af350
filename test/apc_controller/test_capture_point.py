"""Capture-point bound: hand numbers, the LIP it comes from, the leg's mass and COM."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from apc_controller.capture_point import (
    ankle_joints,
    ankle_torque_region,
    ankle_torques,
    capture_point_bound,
    distance_in_halfplanes,
    distance_to_boundary,
    finite_push_force_bound,
    impulse_force_bound,
    lip_omega,
    phase_bounds,
    reference_com_velocity,
)
from apc_controller.controller_config import ControllerConfig
from apc_controller.polygon import SupportPolygon
from msg_tools.errors import ConfigError
from sim_bridge.simulator import SimConfig, Simulator

PAPER_SOLE = SupportPolygon.from_bounds(-0.05, 0.10, -0.05, 0.05)


def test_omega_by_hand():
    assert lip_omega(0.25, 9.81) == pytest.approx(math.sqrt(39.24))  # 6.264 1/s
    with pytest.raises(ConfigError):
        lip_omega(0.0)


@pytest.mark.parametrize(
    ("angle_deg", "expected"),
    [
        (0.0, 0.0875),  # 0.10 - 0.0125
        (180.0, 0.0625),  # 0.0125 + 0.05
        (90.0, 0.05),
        (-90.0, 0.05),
        (45.0, 0.05 * math.sqrt(2.0)),  # leaves through y = 0.05 first
        (135.0, 0.05 * math.sqrt(2.0)),  # x edge at 0.0625 / cos 45 = 0.088 is farther
    ],
)
def test_distance_to_the_sole_edge_by_hand(angle_deg, expected):
    a = math.radians(angle_deg)
    d = distance_to_boundary(PAPER_SOLE, (0.0125, 0.0), (math.cos(a), math.sin(a)))
    assert d == pytest.approx(expected, abs=1e-12)


def test_distance_outside_is_negative_and_direction_is_normalised():
    assert distance_to_boundary(PAPER_SOLE, (0.12, 0.0), (3.0, 0.0)) == pytest.approx(-0.02)
    with pytest.raises(ConfigError):
        distance_to_boundary(PAPER_SOLE, (0.0, 0.0), (0.0, 0.0))


def test_force_bounds_by_hand():
    # m = 3 kg, ω = 7 1/s, d = 0.05 m, T = 0.125 s
    assert impulse_force_bound(3.0, 7.0, 0.05, 0.125) == pytest.approx(8.4)  # 3·7·0.05/0.125
    finite = 3.0 * 49.0 * 0.05 / (1.0 - math.exp(-0.875))  # 7.35 / 0.5831 = 12.605
    assert finite_push_force_bound(3.0, 7.0, 0.05, 0.125) == pytest.approx(finite)
    assert finite == pytest.approx(12.605, abs=1e-3)
    assert impulse_force_bound(3.0, 7.0, -0.01, 0.125) == 0.0


def test_finite_bound_tends_to_the_impulse_bound_for_short_pushes():
    for T in (1e-3, 1e-5):
        ratio = finite_push_force_bound(3.0, 7.0, 0.05, T) / impulse_force_bound(3.0, 7.0, 0.05, T)
        assert ratio == pytest.approx(1.0 + 7.0 * T / 2.0, rel=1e-3)  # x / (1 - e^-x) ≈ 1 + x/2


def _lip_capture_point_after(m, omega, c0, cop, force, T, steps=20000):
    """Integrate c̈ = ω²(c - p) + F/m (1-D) for T with a fine RK4; return ξ = c + ċ/ω."""
    h = T / steps

    def f(x):
        return np.array([x[1], omega**2 * (x[0] - cop) + force / m])

    x = np.array([c0, 0.0])
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x[0] + x[1] / omega


def test_finite_bound_puts_the_lip_capture_point_on_the_edge():
    m, omega, d, T = 3.0, 7.5, 0.06, 0.125
    force = finite_push_force_bound(m, omega, d, T)
    xi = _lip_capture_point_after(m, omega, 0.0, d, force, T)  # CoP on the edge throughout
    assert xi == pytest.approx(d, abs=1e-9)


def test_impulse_bound_puts_the_capture_point_on_the_edge():
    m, omega, d, T = 3.0, 7.5, 0.06, 0.125
    force = impulse_force_bound(m, omega, d, T)
    dv = force * T / m  # the impulse, no displacement during the push
    assert 0.0 + dv / omega == pytest.approx(d)


def test_leg_mass_and_com_agree_with_pybullet():
    config = ControllerConfig()
    q_r = config.make_trajectory().sample(1.0)[0]
    bound = capture_point_bound(config.make_model(), q_r, PAPER_SOLE, 0.0)
    with Simulator(SimConfig()) as sim:
        sim.reset(q_r)
        com, _ = sim.center_of_mass()
        mass = sim.total_mass
    assert bound.mass == pytest.approx(mass, abs=1e-9)
    assert bound.mass == pytest.approx(3.0036, abs=1e-9)  # Table 1 + the 0.5036 kg trunk
    np.testing.assert_allclose(bound.com, com, atol=1e-6)


def test_leg_bound_by_hand():
    config = ControllerConfig()
    (b0, b90) = phase_bounds(config, 1.0, [0.0, math.pi / 2])
    cx, _, z = b0.com
    omega = math.sqrt(9.81 / z)
    assert b0.omega == pytest.approx(omega)
    assert b0.distance == pytest.approx(0.10 - cx)
    assert b0.force == pytest.approx(b0.mass * omega * (0.10 - cx) / 0.125)
    assert b90.force == pytest.approx(b0.mass * omega * 0.05 / 0.125)
    # numbers of the paper's leg at t = 1 s: z_c ≈ 0.173 m, ω ≈ 7.54 1/s
    assert z == pytest.approx(0.1728, abs=1e-3)
    assert b90.force == pytest.approx(9.05, abs=0.02)
    assert b0.force_finite / b0.force == pytest.approx(
        b0.omega * 0.125 / -math.expm1(-b0.omega * 0.125)
    )


def test_reference_com_velocity_shift_is_small():
    config = ControllerConfig()
    for t in (1.0, 1.59, 2.5):
        v = reference_com_velocity(config, t)
        assert np.hypot(*v) / 7.5 < 2e-3  # [m] the ξ shift the bound neglects


def test_ankle_joints_of_the_paper_leg():
    assert ankle_joints(ControllerConfig().make_model()) == ("ankle_roll", "ankle_pitch")


@pytest.mark.parametrize("t", [0.5, 1.0, 2.5])
def test_ankle_torques_of_a_ground_force_equal_pinocchio_inverse_dynamics(t):
    """For any q̈, the ground force of the model at its CoP gives the ankle torques of RNEA."""
    config = ControllerConfig()
    model = config.make_model()
    q, v, _ = config.make_trajectory().sample(t)
    model.update(q, np.zeros_like(v))  # at rest: the bound's assumption
    rng = np.random.default_rng(7)
    for _ in range(5):
        qdd = rng.normal(size=5)
        w = model.ground_reaction(qdd)
        cop = np.array([-w[4] / w[2], w[3] / w[2]])
        got = ankle_torques(model, cop, w[:3], ("ankle_roll", "ankle_pitch"))
        np.testing.assert_allclose(got, model.tau(qdd)[:2], rtol=0, atol=1e-9)


def test_ankle_torque_region_holds_the_static_torque_and_its_edge_reaches_the_limit():
    config = ControllerConfig()
    model = config.make_model()
    q = config.make_trajectory().sample(2.5)[0]
    omega = 8.0
    region = ankle_torque_region(model, q, omega, 2.0)
    # CoP under the COM: the LIP's force is vertical, the torque is the static gravity torque.
    np.testing.assert_allclose(region.torque_at_com, model.gravity_torque(q)[:2], atol=1e-12)
    # Along +x the pitch row is met at |τ| = 2 N·m, computed again from the LIP's force there.
    c = model.total_com()
    rows = slice(2, 4)
    d = distance_in_halfplanes(region.normals[rows], region.offsets[rows], c[:2], (1.0, 0.0))
    p = c[:2] + np.array([d, 0.0])
    m = model.total_mass
    force = np.array([m * omega**2 * (c[0] - p[0]), 0.0, 9.81 * m])
    model.update(q, np.zeros(5))
    assert abs(ankle_torques(model, p, force, ("ankle_pitch",))[0]) == pytest.approx(2.0)


def test_torque_limited_bound_is_the_sole_bound_with_strong_ankles_and_smaller_with_weak_ones():
    config = ControllerConfig()
    strong = phase_bounds(dataclasses.replace(config, effort_limits=100.0), 2.5, [0.0, math.pi / 2])
    paper = phase_bounds(config, 2.5, [0.0, math.pi / 2])
    weak = phase_bounds(dataclasses.replace(config, effort_limits=1.0), 2.5, [0.0, math.pi / 2])
    for b in strong:
        assert b.distance_torque == b.distance and b.limited_by == "sole"
    # Table 1's 2 N·m: the ankle pitch, not the toe, limits forward pushes; sideways the sole.
    assert paper[0].limited_by == "ankle_pitch" and paper[0].force_torque < 0.95 * paper[0].force
    assert paper[1].limited_by == "sole" and paper[1].force_torque == paper[1].force
    assert weak[0].force_torque < paper[0].force_torque
    assert weak[1].limited_by == "ankle_roll"
