"""Generality: a second robot (urdf/apc_leg_tall.urdf: heavier, taller trunk, other names) and a
six-joint variant of it run through the controller and the offline loop, configured only."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from apc_controller.controller import ApcController, RobotState
from apc_controller.controller_config import ControllerConfig
from apc_controller.loop import OfflineLog, run_offline
from apc_controller.model import LegModel
from apc_controller.projection import METHODS
from sim_bridge.push import Push
from sim_bridge.simulator import SimConfig

REPO = Path(__file__).resolve().parents[2]
TALL = str(REPO / "urdf" / "apc_leg_tall.urdf")
#: Not the URDF's chain order: the joint order comes from the configuration.
JOINTS = ("hip_x", "hip_y", "knee_y", "ankle_y", "ankle_x")
Q0 = (0.0, 0.2, -0.4, 0.2, 0.0)  # in JOINTS order: the squat's first pose
FOOT, SENSOR = "sole_plate", "ankle_x"
SETTLE = 0.05  # [s]
FLAT = 1e-3  # [rad]
PUSH_START = 1.5  # [s]


def sim_config(urdf: str = TALL, joints=JOINTS, q0=Q0) -> SimConfig:
    return SimConfig(
        urdf_path=urdf,
        joint_names=joints,
        initial_positions=q0,
        foot_link=FOOT,
        ankle_sensor_joint=SENSOR,
    )


def controller_config(urdf: str = TALL, joints=JOINTS, **kw) -> ControllerConfig:
    return ControllerConfig(
        urdf_path=urdf,
        joints=joints,
        foot_link=FOOT,
        ankle_sensor_joint=SENSOR,
        squat_joints=("ankle_y", "knee_y", "hip_y"),
        squat_ratios=(1.0, -2.0, 1.0),
        **kw,
    )


def test_the_tall_leg_is_the_documented_robot() -> None:
    model = LegModel(TALL, FOOT, JOINTS)
    paper = LegModel()
    assert model.total_mass == pytest.approx(3.5)
    assert model.total_mass - paper.total_mass == pytest.approx(1.0 - 0.5036)
    assert model.foot_mass == pytest.approx(paper.foot_mass)
    model.update(np.zeros(5), np.zeros(5))
    paper.update(np.zeros(5), np.zeros(5))
    assert model.total_com()[2] > paper.total_com()[2] + 0.02  # taller
    # the waist frame is at the hip, 0.28 m up; the trunk's 1 kg is 0.10 m above it
    _, hip = model.joint_frame("hip_x")
    assert hip[2] == pytest.approx(0.28)
    pm = model.model
    data = pm.createData()
    pin.framesForwardKinematics(pm, data, np.zeros(5))
    assert data.oMf[pm.getFrameId("trunk")].translation[2] == pytest.approx(0.38)
    assert pm.inertias[pm.frames[pm.getFrameId("trunk")].parentJoint].mass == pytest.approx(
        0.435 + 1.0
    )  # waist + trunk on the hip_x joint
    assert model.joint_names == JOINTS
    with pytest.raises(Exception, match="valid names"):
        LegModel(TALL, "foot")  # the paper's foot name is not in this robot


def test_configuration_must_name_this_robots_links() -> None:
    with pytest.raises(Exception, match="ankle_roll"):
        ApcController(controller_config(joints=("ankle_roll",) + JOINTS[1:]))
    ctrl = ApcController(controller_config())
    assert ctrl.model.joint_names == JOINTS and ctrl.config.kp == (50.0,) * 5


@pytest.fixture(scope="module")
def squat() -> OfflineLog:
    return run_offline(sim_config(), controller_config(), (), 10.0)


def test_tall_leg_stands_and_tracks_the_squat(squat: OfflineLog) -> None:
    err = squat.tracking_error
    late = squat.t > SETTLE
    print(
        f"tall leg squat: max |q - q_ref| {err.max():.2e} rad (after {SETTLE} s "
        f"{err[late].max():.2e}), max tilt {squat.max_tilt():.2e} rad, max |tau| "
        f"{np.abs(squat.tau).max(axis=0).round(3)} N·m"
    )
    assert len(squat) == 10_000 and not squat.ever_fallen()
    assert err[late].max() < 1e-3 and err.max() < 2e-3
    assert squat.max_tilt() < FLAT
    assert not squat.active.any() and not squat.saturated.any()
    model, contact = squat.zmp_pairs()
    flat = (squat.t[:-1] > SETTLE) & (squat.foot_tilt[1:] < FLAT)
    assert np.abs(model[flat] - contact[flat]).max() < 1e-3


@pytest.mark.parametrize("force", [(0.0, 5.0, 0.0), (-6.0, 0.0, 0.0)], ids=["5N-side", "6N-back"])
def test_tall_leg_push_apc_is_not_worse_than_id(force) -> None:
    push = Push("trunk", force, (0.0, 0.0, 0.0), PUSH_START, 0.125)
    tilt, active = {}, {}
    for name in ("id", *METHODS):
        mode, method = ("id", "orthogonal") if name == "id" else ("apc", name)
        log = run_offline(
            sim_config(), controller_config(mode=mode, apc_method=method), [push], 3.0
        )
        assert not log.ever_fallen(), name
        tilt[name] = float(log.foot_tilt[log.t >= PUSH_START].max())
        active[name] = int(log.active.sum())
    print(
        f"tall leg, push {force} N: max tilt [deg] "
        + ", ".join(f"{k} {math.degrees(v):.3f} ({active[k]} active)" for k, v in tilt.items())
    )
    for name in METHODS:
        assert tilt[name] <= tilt["id"] + 1e-5, name


# -- six joints ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def six_joint_urdf(tmp_path_factory) -> str:
    """The tall leg with the trunk on a pitch joint (trunk_y) instead of welded: 6 joints."""
    text = Path(TALL).read_text()
    start = text.index('  <joint name="trunk_joint" type="fixed">')
    end = text.index("  </joint>", start) + len("  </joint>")
    joint = """  <joint name="trunk_y" type="revolute">
    <parent link="waist"/>
    <child link="trunk"/>
    <origin xyz="0 0 0.06" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.5" upper="0.5" effort="2.0" velocity="10.0"/>
  </joint>"""
    text = text[:start] + joint + text[end:]
    # the trunk's mass stays 0.10 m above the waist: 0.04 m above the new joint
    text = text.replace(
        '<origin xyz="0 0 0"/>\n      <mass value="1.0"/>',
        '<origin xyz="0 0 0.04"/>\n      <mass value="1.0"/>',
    )
    path = tmp_path_factory.mktemp("urdf") / "apc_leg_tall_6dof.urdf"
    path.write_text(text.replace('name="apc_leg_tall"', 'name="apc_leg_tall_6dof"'))
    return str(path)


SIX = ("ankle_x", "ankle_y", "knee_y", "hip_y", "hip_x", "trunk_y")
Q0_SIX = (0.0, 0.2, -0.4, 0.2, 0.0, 0.0)


def test_six_joints_model_qp_and_estimate(six_joint_urdf) -> None:
    model = LegModel(six_joint_urdf, FOOT, SIX)
    assert model.nv == 6 and model.total_mass == pytest.approx(3.5)
    config = controller_config(six_joint_urdf, SIX, apc_method="qp", use_disturbance_estimate=True)
    assert config.kp == (50.0,) * 6 and config.effort_limits == (2.0,) * 6
    ctrl = ApcController(config, model)
    q = np.array(Q0_SIX) + np.array([0.0, -0.3, 0.0, 0.0, 0.0, 0.2])  # leaning back
    cmd = ctrl.step(RobotState(0.0, q, np.zeros(6), np.array([0, 0, 34.3, 0, -0.3, 0.0])))
    assert cmd.tau.shape == (6,) and cmd.projection_active and cmd.status == "projected"
    assert ctrl.qp.C.shape == (4 + 5 + 6, 6) and ctrl.qp.labels[-1] == "tau[trunk_y]"
    assert ctrl.polygon.contains(cmd.zmp_model, tol=1e-6)
    assert cmd.disturbance_estimate.shape == (6,)


@pytest.mark.parametrize("method", list(METHODS))
def test_six_joints_closed_loop_stands_and_survives_a_push(six_joint_urdf, method) -> None:
    push = Push("trunk", (0.0, 5.0, 0.0), (0.0, 0.0, 0.0), 0.5, 0.125)
    log = run_offline(
        sim_config(six_joint_urdf, SIX, Q0_SIX),
        controller_config(six_joint_urdf, SIX, apc_method=method, use_disturbance_estimate=True),
        [push],
        1.5,
    )
    before = log.t < 0.5
    print(
        f"6 joints, {method}: max err before the push {log.tracking_error[before].max():.2e} rad"
        f", max tilt {math.degrees(log.max_tilt()):.3f} deg, active {log.active.sum()} steps, "
        f"fallbacks {log.counters.fallbacks}, method fallbacks {log.counters.method_fallbacks}"
    )
    assert not log.ever_fallen() and log.counters.fallbacks == 0
    assert log.tracking_error[before & (log.t > SETTLE)].max() < 1e-3
    assert log.tau.shape[1] == 6
