"""sole_tilt against PyBullet's own rotation matrix (an independent implementation)."""

from __future__ import annotations

import math

import numpy as np
import pybullet

from msg_tools.geometry import sole_tilt, sole_tilt_of, zmp_from_wrench


def test_sole_tilt_is_the_angle_of_the_rotated_z_axis_for_one_and_many_quaternions():
    rng = np.random.default_rng(7)
    quats = rng.normal(size=(200, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    expected = []
    for q in quats:
        r = pybullet.getMatrixFromQuaternion(q.tolist())  # row-major 3x3
        expected.append(math.acos(max(-1.0, min(1.0, r[8]))))
    np.testing.assert_allclose(sole_tilt(quats), expected, atol=1e-12)
    np.testing.assert_allclose(sole_tilt(quats[3]), expected[3], atol=1e-12)
    # Not normalized: the same angle. Upright and upside down: 0 and pi.
    np.testing.assert_allclose(sole_tilt(3.0 * quats[:5]), expected[:5], atol=1e-12)
    assert float(sole_tilt([0.0, 0.0, 0.0, 1.0])) == 0.0
    assert float(sole_tilt([1.0, 0.0, 0.0, 0.0])) == math.pi
    # The one-quaternion form of the 1 kHz loop: the same angles, in plain floats.
    np.testing.assert_allclose([sole_tilt_of(*q) for q in 3.0 * quats], expected, atol=1e-12)
    assert sole_tilt_of(0.0, 0.0, 0.0, 1.0) == 0.0 and sole_tilt_of(1.0, 0.0, 0.0, 0.0) == math.pi
    assert math.isnan(sole_tilt_of(0.0, 0.0, 0.0, 0.0))
    assert math.isnan(sole_tilt_of(math.nan, 0.0, 0.0, 1.0))


def test_zmp_from_wrench_by_hand() -> None:
    # 10 N straight up at (0.03, -0.01): mx = y fz = -0.1, my = -x fz = -0.3
    np.testing.assert_allclose(
        zmp_from_wrench(np.array([0, 0, 10, -0.1, -0.3, 0]), 1.0), [0.03, -0.01]
    )
    assert zmp_from_wrench(np.array([0, 0, 0.5, 0, 0, 0]), 1.0) is None
    assert zmp_from_wrench(np.array([0, 0, -5, 0, 0, 0]), 1.0) is None
    assert zmp_from_wrench(np.array([0, 0, np.nan, 0, 0, 0]), 1.0) is None
    assert zmp_from_wrench(np.array([0, 0, 10, np.inf, 0, 0]), 1.0) is None
