"""Reference trajectories: analytic derivatives against finite differences, start at rest."""

from __future__ import annotations

import numpy as np
import pytest

from apc_controller.model import LegModel
from apc_controller.trajectory import HoldPose, SquatTrajectory, squat_profile
from msg_tools.errors import ConfigError, FrameNotFoundError


def test_profile_derivatives_by_finite_differences() -> None:
    h = 1e-5
    for t in np.linspace(-1.0, 11.0, 97):
        s, ds, dds = squat_profile(t, 5.0)
        sp, dsp, _ = squat_profile(t + h, 5.0)
        sm, dsm, _ = squat_profile(t - h, 5.0)
        assert ds == pytest.approx((sp - sm) / (2 * h), abs=1e-8)
        assert dds == pytest.approx((dsp - dsm) / (2 * h), abs=1e-8)
        assert 0.0 <= s <= 1.0


def test_squat_shape_and_start_at_rest() -> None:
    traj = SquatTrajectory()
    q, v, a = traj.sample(0.0)
    np.testing.assert_allclose(q, [0.0, 0.2, -0.4, 0.2, 0.0])
    np.testing.assert_array_equal(v, 0.0)
    np.testing.assert_array_equal(a, 0.0)
    np.testing.assert_allclose(traj.initial_pose, q)
    q_bottom, v_bottom, _ = traj.sample(2.5)  # half a period: deepest
    np.testing.assert_allclose(q_bottom, [0.0, 0.6, -1.2, 0.6, 0.0])
    np.testing.assert_allclose(v_bottom, 0.0, atol=1e-12)
    for t in np.linspace(0.0, 10.0, 41):  # trunk upright: ankle + knee + hip pitch = 0
        q, v, a = traj.sample(t)
        assert q[1] + q[2] + q[3] == pytest.approx(0.0, abs=1e-15)
        assert q[0] == q[4] == 0.0
    np.testing.assert_allclose(traj.sample(5.0)[0], traj.sample(0.0)[0], atol=1e-15)


def test_squat_vectors_by_finite_differences() -> None:
    traj = SquatTrajectory(theta0=0.1, depth=0.5, period=3.0)
    h = 1e-5
    for t in np.linspace(0.0, 6.0, 31):
        q, v, a = traj.sample(t)
        qp, vp, _ = traj.sample(t + h)
        qm, vm, _ = traj.sample(t - h)
        np.testing.assert_allclose(v, (qp - qm) / (2 * h), atol=1e-8)
        np.testing.assert_allclose(a, (vp - vm) / (2 * h), atol=1e-8)


def test_default_squat_stays_inside_the_urdf_limits() -> None:
    model = LegModel()
    traj = SquatTrajectory()
    for t in np.linspace(0.0, 5.0, 101):
        q, _, _ = traj.sample(t)
        assert np.all(q >= model.lower_limits) and np.all(q <= model.upper_limits)


def test_custom_joints_and_ratios() -> None:
    traj = SquatTrajectory(("a", "k", "h", "yaw"), 0.1, 0.2, 4.0, {"a": 1.0, "k": -2.0, "h": 1.0})
    assert traj.sample(0.0)[0].shape == (4,)
    with pytest.raises(FrameNotFoundError, match="elbow"):
        SquatTrajectory(ratios={"elbow": 1.0})
    with pytest.raises(ConfigError, match="period=0"):
        SquatTrajectory(period=0.0)
    with pytest.raises(ConfigError, match="depth=nan"):
        SquatTrajectory(depth=float("nan"))
    with pytest.raises(ConfigError, match="base"):
        SquatTrajectory(base=[0.0, 0.0])


def test_hold_pose() -> None:
    hold = HoldPose([0.0, 0.1, -0.2, 0.1, 0.0])
    q, v, a = hold.sample(3.0)
    np.testing.assert_allclose(q, [0.0, 0.1, -0.2, 0.1, 0.0])
    np.testing.assert_array_equal(v, 0.0)
    np.testing.assert_array_equal(a, 0.0)
    q[0] = 5.0  # callers may scribble on what they get
    assert hold.sample(0.0)[0][0] == 0.0
    with pytest.raises(ConfigError, match="5 finite"):
        HoldPose([0.0, 0.1])
