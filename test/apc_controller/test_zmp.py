"""ZMP from a wrench, the affine ZMP map (Eq. 13), ZMP-planes (Eq. 14, 16), the ankle sensor."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from apc_controller.model import LegModel
from apc_controller.zmp import ZmpMap, ground_wrench_from_ankle_sensor
from msg_tools.geometry import zmp_from_wrench

G = np.array([0.0, 0.0, -9.81])


def model_at(seed: int) -> tuple[LegModel, np.random.Generator]:
    rng = np.random.default_rng(seed)
    model = LegModel()
    q = rng.uniform(model.lower_limits, model.upper_limits) * 0.5
    model.update(q, rng.normal(size=model.nv))
    return model, rng


def test_zmp_map_is_the_zmp_of_the_model_wrench() -> None:
    model, rng = model_at(0)
    zmap = ZmpMap(*model.ground_reaction_affine(), min_normal_force=1.0)
    for _ in range(20):
        a = rng.normal(size=model.nv)
        np.testing.assert_allclose(
            zmap.zmp(a), zmp_from_wrench(model.ground_reaction(a), 1.0), atol=1e-12
        )
        assert zmap.normal_force(a) == pytest.approx(model.ground_reaction(a)[2], abs=1e-12)
    # the guard: push the normal force below the minimum along beta
    a = -(zmap.beta0 - 0.5) * zmap.beta / (zmap.beta @ zmap.beta)
    assert zmap.normal_force(a) == pytest.approx(0.5)
    assert zmap.zmp(a) is None


def test_planes_are_the_papers_gamma_and_eta() -> None:
    model, rng = model_at(1)
    A, b = model.ground_reaction_affine()
    zmap = ZmpMap(A, b)
    # Eq. 9-10: M_y = alpha0 + alpha q̈ (row my), R_z = beta0 + beta q̈ (row fz)
    alpha, alpha0, beta, beta0 = A[4], b[4], A[2], b[2]
    x_t = 0.07
    gamma, gamma0 = zmap.plane_x(x_t)
    # from x (β0 + β·q̈) = -(α0 + α·q̈)
    np.testing.assert_allclose(gamma, alpha + x_t * beta, atol=1e-15)
    assert gamma0 == pytest.approx(alpha0 + x_t * beta0)
    w, w0 = zmap.edge_plane(np.array([1.0, 0.0]), x_t)
    np.testing.assert_allclose(w, -gamma, atol=1e-15)
    assert w0 == pytest.approx(-gamma0)
    y_t = -0.03
    eta, eta0 = zmap.plane_y(y_t)
    np.testing.assert_allclose(eta, A[3] - y_t * beta, atol=1e-15)
    w, w0 = zmap.edge_plane(np.array([0.0, 1.0]), y_t)
    np.testing.assert_allclose(w, eta, atol=1e-15)
    assert w0 == pytest.approx(eta0)
    # any q̈ on a plane has its ZMP on the target; the plane value is fz (a·p - offset)
    for plane, axis, target in ((zmap.plane_x(x_t), 0, x_t), (zmap.plane_y(y_t), 1, y_t)):
        wv, wv0 = plane
        for _ in range(20):
            a = rng.normal(size=model.nv)
            a_on = a - wv * (wv @ a + wv0) / (wv @ wv)
            assert zmap.zmp(a_on)[axis] == pytest.approx(target, abs=1e-12)
    a_dir = np.array([0.6, 0.8])
    w, w0 = zmap.edge_plane(a_dir, 0.02)
    for _ in range(10):
        a = rng.normal(size=model.nv)
        expected = zmap.normal_force(a) * (a_dir @ zmap.zmp(a) - 0.02)
        assert w @ a + w0 == pytest.approx(expected, abs=1e-10)


def test_ankle_sensor_foot_alone() -> None:
    # Nothing above the ankle: the ground carries the foot's weight under its COM.
    com = np.array([0.025, 0.0, 0.02])
    w = ground_wrench_from_ankle_sensor(np.zeros(6), 0.04, 0.656, com, G)
    np.testing.assert_allclose(w[:3], [0, 0, 0.656 * 9.81])
    np.testing.assert_allclose(zmp_from_wrench(w, 1.0), [0.025, 0.0], atol=1e-15)


def test_ankle_sensor_agrees_with_the_model_ground_reaction() -> None:
    """Sensor reading synthesised from RNEA's force at the ankle (roll 0: axes parallel)."""
    model = LegModel()
    pm = model.model
    data = pm.createData()
    rng = np.random.default_rng(2)
    ankle = pm.jointPlacements[1].translation
    for _ in range(20):
        q = rng.uniform(model.lower_limits, model.upper_limits) * 0.5
        q[0] = 0.0  # ankle roll: the sensor frame stays parallel to the sole
        v, a = rng.normal(size=5), rng.normal(size=5)
        pin.rnea(pm, data, q, v, a)
        f = data.f[1]  # foot on leg, at the ankle, ankle_link axes (= sole axes here)
        reading = np.concatenate([f.linear, f.angular])
        ground = ground_wrench_from_ankle_sensor(
            reading, ankle[2], model.foot_mass, model.foot_com, model.gravity
        )
        model.update(q, v)
        np.testing.assert_allclose(ground, model.ground_reaction(a), atol=1e-12)


def test_ankle_sensor_in_a_rolled_frame() -> None:
    """With ankle roll the sensor axes turn: rotate them back with the model's joint frame."""
    model = LegModel()
    pm = model.model
    data = pm.createData()
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(model.lower_limits, model.upper_limits) * 0.5
        v, a = rng.normal(size=5), rng.normal(size=5)
        pin.rnea(pm, data, q, v, a)
        f = data.f[1]  # in ankle_link axes (turned by the roll angle)
        reading = np.concatenate([f.linear, f.angular])
        model.update(q, v)
        R, pos = model.joint_frame("ankle_roll")
        np.testing.assert_allclose(pos, [0, 0, 0.04], atol=1e-15)
        ground = ground_wrench_from_ankle_sensor(
            reading, 0.0, model.foot_mass, model.foot_com, model.gravity, R, pos
        )
        np.testing.assert_allclose(ground, model.ground_reaction(a), atol=1e-12)
