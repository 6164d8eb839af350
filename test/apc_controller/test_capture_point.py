"""Capture-point bound: hand numbers, the LIP it comes from, the leg's mass and COM."""

from __future__ import annotations

import math

import numpy as np
import pytest

from apc_controller.capture_point import (
    capture_point_bound,
    distance_to_boundary,
    finite_push_force_bound,
    impulse_force_bound,
    lip_omega,
    phase_bounds,
    reference_com_velocity,
)
from apc_controller.controller import ControllerConfig
from apc_controller.errors import ConfigError
from apc_controller.polygon import SupportPolygon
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
