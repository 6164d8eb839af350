"""LegModel against Pinocchio's own algorithms and an independent ground-reaction computation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from apc_controller.model import LegModel, fixed_root_inertia
from apc_controller.zmp import ZmpMap
from msg_tools.errors import ConfigError, FrameNotFoundError
from msg_tools.geometry import zmp_from_wrench
from msg_tools.paths import default_urdf

PAPER_JOINTS = ("ankle_roll", "ankle_pitch", "knee", "hip_pitch", "hip_roll")


def variant_urdf(tmp_path: Path) -> Path:
    """The paper's leg with a heavier trunk, a 6th joint (trunk yaw) and a plate welded to the foot.

    Exercises the generality the core promises: no hard-coded joint count, and the mass fixed
    to the foot (which Pinocchio leaves out) gathered across fixed joints.
    """
    text = default_urdf().read_text()
    text = text.replace('<mass value="0.5036"/>', '<mass value="1.2"/>')
    text = text.replace(
        '<joint name="trunk_joint" type="fixed">',
        '<joint name="trunk_yaw" type="revolute"><axis xyz="0 0 1"/>'
        '<limit lower="-1" upper="1" effort="3.0" velocity="5"/>',
    )
    plate = (
        '<link name="plate"><inertial><origin xyz="0.01 0.02 0.005"/><mass value="0.2"/>'
        '<inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial></link>'
        '<joint name="plate_joint" type="fixed"><parent link="foot"/><child link="plate"/>'
        '<origin xyz="0.03 0 0.01" rpy="0 0 1.5707963267948966"/></joint>'
    )
    text = text.replace("</robot>", plate + "</robot>")
    path = tmp_path / "variant.urdf"
    path.write_text(text)
    return path


@pytest.fixture(params=["paper", "variant"])
def leg(request, tmp_path) -> LegModel:
    if request.param == "paper":
        return LegModel()
    return LegModel(variant_urdf(tmp_path))


def random_state(model: LegModel, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    lo, hi = model.lower_limits, model.upper_limits
    q = rng.uniform(lo, hi)
    v = rng.normal(scale=2.0, size=model.nv)
    a = rng.normal(scale=10.0, size=model.nv)
    return q, v, a


def ground_reaction_by_rnea(model: LegModel, q, v, a) -> np.ndarray:
    """Independent: RNEA's force on the first moving body, moved to the sole, minus foot weight."""
    pm = model.model
    data = pm.createData()
    pin.rnea(pm, data, q, v, a)
    wrench_on_leg = np.zeros(6)
    for jid in range(1, pm.njoints):
        if pm.parents[jid] == 0:  # each joint on the foot carries its subtree's force
            f = data.liMi[jid].act(data.f[jid])  # liMi = oMi here (parent is the universe)
            wrench_on_leg += np.concatenate([f.linear, f.angular])
    g = np.array(pm.gravity.linear)
    weight = model.foot_mass * g
    foot_weight = np.concatenate([weight, np.cross(model.foot_com, weight)])
    return wrench_on_leg - foot_weight  # foot: R + W_f - F_on_leg = 0


def ground_reaction_by_momentum_fd(model: LegModel, q, v, a, eps: float = 3e-4) -> np.ndarray:
    """Independent: 5-point finite differences of the centroidal momentum along q(t)."""
    pm = model.model
    data = pm.createData()

    def momentum_at(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        qt = q + v * t + 0.5 * a * t * t
        vt = v + a * t
        pin.ccrba(pm, data, qt, vt)
        c = data.com[0].copy()
        h = data.hg.vector.copy()  # [p; k_G]
        # angular momentum about the sole origin: k_O = k_G + c × p
        return np.concatenate([h[:3], h[3:] + np.cross(c, h[:3])]), c, h

    stencil = {-2: 1.0, -1: -8.0, 1: 8.0, 2: -1.0}
    rate = sum(w * momentum_at(k * eps)[0] for k, w in stencil.items()) / (12.0 * eps)
    _, c, _ = momentum_at(0.0)
    g = np.array(pm.gravity.linear)
    m, mf = model.moving_mass, model.foot_mass
    f = rate[:3] - (m + mf) * g
    n = rate[3:] - np.cross(m * c + mf * model.foot_com, g)
    return np.concatenate([f, n])


def test_paper_model_facts() -> None:
    model = LegModel()
    assert model.joint_names == PAPER_JOINTS
    assert model.nv == 5
    assert model.foot_mass == pytest.approx(0.656)
    np.testing.assert_allclose(model.foot_com, [0.025, 0.0, 0.02])
    assert model.total_mass == pytest.approx(3.0036, abs=1e-12)
    np.testing.assert_allclose(model.effort_limits, [2.0] * 5)
    np.testing.assert_allclose(model.lower_limits, [-0.5, -0.8, -2.3, -0.6, -0.5])
    np.testing.assert_allclose(model.upper_limits, [0.5, 1.0, 0.0, 1.6, 0.5])


def test_foot_inertia_matches_what_pinocchio_puts_on_the_universe(leg: LegModel) -> None:
    inertia = leg.model.inertias[0]
    assert leg.foot_mass == pytest.approx(inertia.mass, abs=1e-12)
    np.testing.assert_allclose(leg.foot_com, inertia.lever, atol=1e-12)


def test_fixed_root_inertia_gathers_welded_links(tmp_path) -> None:
    mass, com = fixed_root_inertia(variant_urdf(tmp_path), "foot")
    assert mass == pytest.approx(0.856)
    # plate COM: joint at (0.03, 0, 0.01) rotated 90° about z: (0.01, 0.02, .005) -> (-0.02, 0.01)
    plate = np.array([0.03 - 0.02, 0.01, 0.015])
    np.testing.assert_allclose(com, (0.656 * np.array([0.025, 0, 0.02]) + 0.2 * plate) / 0.856)


def test_inertia_matrix_and_nle_equal_pinocchio(leg: LegModel) -> None:
    rng = np.random.default_rng(1)
    pm = leg.model
    data = pm.createData()
    for _ in range(20):
        q, v, a = random_state(leg, rng)
        leg.update(q, v)
        np.testing.assert_array_equal(leg.D, leg.D.T)
        np.testing.assert_allclose(leg.D, pin.crba(pm, data, q), atol=1e-12)
        np.testing.assert_allclose(leg.nle, pin.rnea(pm, data, q, v, np.zeros(leg.nv)), atol=1e-12)
        np.testing.assert_allclose(leg.tau(a), pin.rnea(pm, data, q, v, a), atol=1e-11)
        np.testing.assert_allclose(leg.qdd_from_tau(leg.tau(a)), a, atol=1e-9)
        np.testing.assert_allclose(leg.com, pin.centerOfMass(pm, data, q), atol=1e-14)


def test_ground_reaction_affine_equals_rnea_and_momentum_rate(leg: LegModel) -> None:
    rng = np.random.default_rng(2)
    worst_rnea = worst_fd = 0.0
    for _ in range(30):
        q, v, a = random_state(leg, rng)
        leg.update(q, v)
        A, b = leg.ground_reaction_affine()
        w = A @ a + b
        np.testing.assert_allclose(leg.ground_reaction(a), w, atol=1e-12)
        worst_rnea = max(worst_rnea, np.abs(w - ground_reaction_by_rnea(leg, q, v, a)).max())
        worst_fd = max(worst_fd, np.abs(w - ground_reaction_by_momentum_fd(leg, q, v, a)).max())
    assert worst_rnea < 1e-9
    assert worst_fd < 1e-9


def test_affine_zmp_equals_zmp_of_the_independent_wrench(leg: LegModel) -> None:
    rng = np.random.default_rng(3)
    for _ in range(30):
        q, v, a = random_state(leg, rng)
        a *= 0.1  # keep the normal force positive
        leg.update(q, v)
        zmap = ZmpMap(*leg.ground_reaction_affine())
        expected = zmp_from_wrench(ground_reaction_by_rnea(leg, q, v, a), 1e-6)
        np.testing.assert_allclose(zmap.zmp(a), expected, atol=1e-9)


def test_at_rest_the_zmp_is_the_ground_projection_of_the_com_with_the_foot(leg: LegModel) -> None:
    rng = np.random.default_rng(4)
    for _ in range(10):
        q, _, _ = random_state(leg, rng)
        leg.update(q, np.zeros(leg.nv))
        A, b = leg.ground_reaction_affine()
        assert b[2] == pytest.approx(leg.total_mass * 9.81, rel=1e-12)
        np.testing.assert_allclose(b[:2], 0.0, atol=1e-12)
        zmp = zmp_from_wrench(b, 1.0)
        np.testing.assert_allclose(zmp, leg.total_com()[:2], atol=1e-12)


def test_joint_order_is_the_callers(tmp_path) -> None:
    ref = LegModel()
    order = ("knee", "hip_roll", "ankle_roll", "hip_pitch", "ankle_pitch")
    model = LegModel(joint_names=order)
    p = [PAPER_JOINTS.index(n) for n in order]
    rng = np.random.default_rng(5)
    q, v, a = random_state(ref, rng)
    ref.update(q, v)
    model.update(q[p], v[p])
    np.testing.assert_allclose(model.D, ref.D[np.ix_(p, p)], atol=1e-14)
    np.testing.assert_allclose(model.nle, ref.nle[p], atol=1e-14)
    A, b = model.ground_reaction_affine()
    A0, b0 = ref.ground_reaction_affine()
    np.testing.assert_allclose(A, A0[:, p], atol=1e-14)
    np.testing.assert_allclose(b, b0, atol=1e-14)
    np.testing.assert_allclose(model.qdd_from_tau(model.tau(a[p])), a[p], atol=1e-9)
    np.testing.assert_allclose(model.lower_limits, ref.lower_limits[p])
    np.testing.assert_allclose(model.rnea(q[p], v[p], a[p]), ref.rnea(q, v, a)[p], atol=1e-12)
    np.testing.assert_allclose(model.gravity_torque(q[p]), ref.gravity_torque(q)[p], atol=1e-12)


def test_accessors_are_read_only() -> None:
    model = LegModel()
    model.update(np.zeros(5), np.zeros(5))
    A, _ = model.ground_reaction_affine()
    with pytest.raises(ValueError):
        A[0, 0] = 1.0
    with pytest.raises(ValueError):
        model.D[0, 0] = 1.0


def test_bad_names_raise_with_the_valid_ones() -> None:
    with pytest.raises(FrameNotFoundError, match="valid names: .*foot"):
        LegModel(foot_link="toe")
    with pytest.raises(ConfigError, match="root link"):
        LegModel(foot_link="shank")
    with pytest.raises(FrameNotFoundError, match="ankle_roll"):
        LegModel(joint_names=("ankle_roll", "ankle_pitch", "knee", "hip_pitch", "elbow"))
    with pytest.raises(ConfigError, match="each model joint once"):
        LegModel(joint_names=PAPER_JOINTS[:4])
