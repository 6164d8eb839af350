"""ApcController: switching, saturation, safe fallbacks, configuration, cost of a step."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from apc_controller.controller import ApcController, Command, RobotState, _command
from apc_controller.controller_config import ControllerConfig
from apc_controller.zmp import ZmpMap
from msg_tools.errors import ConfigError, FrameNotFoundError
from msg_tools.geometry import zmp_from_wrench

REPO = Path(__file__).resolve().parents[2]
Q0 = np.array([0.0, 0.2, -0.4, 0.2, 0.0])
STANDING = np.array([0.0, 0.0, 29.5, 0.0, -0.33, 0.0])  # ~ the robot's weight over its COM


def state(t: float = 0.0, q=Q0, v=None, wrench=STANDING, ankle=None) -> RobotState:
    return RobotState(
        t, np.array(q, dtype=float), np.zeros(5) if v is None else np.array(v), wrench, ankle
    )


def controllers(**overrides) -> tuple[ApcController, ApcController]:
    apc = ApcController(ControllerConfig(mode="apc", **overrides))
    ident = ApcController(ControllerConfig(mode="id", **overrides), model=apc.model)
    return apc, ident


def near_reference_states(n: int, seed: int = 0) -> list[RobotState]:
    rng = np.random.default_rng(seed)
    traj = ControllerConfig().make_trajectory()
    out = []
    for t in rng.uniform(0.0, 10.0, n):
        q_r, v_r, _ = traj.sample(t)
        out.append(
            state(t, q_r + rng.normal(scale=2e-3, size=5), v_r + rng.normal(scale=1e-2, size=5))
        )
    return out


def test_apc_and_id_are_bit_identical_while_the_projection_is_inactive() -> None:
    apc, ident = controllers()
    for s in near_reference_states(300):
        a, b = apc.step(s), ident.step(s)
        assert not a.projection_active and a.status == "ok"
        assert np.array_equal(a.tau, b.tau)
        assert np.array_equal(a.zmp_model, b.zmp_model)
        assert a.tau.tobytes() == b.tau.tobytes()
    assert apc.counters.activations == 0 and apc.counters.steps == 300


def test_inverse_dynamics_of_the_pd_acceleration() -> None:
    """Eq. 4: tau = D (a_r - KD e_dot - KP e) + h + G, checked against Pinocchio's RNEA."""
    ctrl = ApcController(ControllerConfig(mode="id"))
    pm = ctrl.model.model
    data = pm.createData()
    for s in near_reference_states(20, seed=1):
        cmd = ctrl.step(s)
        q_r, v_r, a_r = ctrl.trajectory.sample(s.time)
        a = a_r - 20.0 * (s.v - v_r) - 50.0 * (s.q - q_r)
        np.testing.assert_allclose(cmd.a_desired, a, atol=1e-12)
        np.testing.assert_allclose(cmd.tau, pin.rnea(pm, data, s.q, s.v, a), atol=1e-12)
        np.testing.assert_allclose(cmd.q_ref, q_r)
        np.testing.assert_allclose(cmd.zmp_measured, zmp_from_wrench(STANDING, 1.0))


def test_projection_activates_for_a_large_commanded_acceleration() -> None:
    # Big limits so that the torques are applied as computed: the model ZMP of the command
    # then lands exactly on the violated edge.
    apc, ident = controllers(effort_limits=(100.0,) * 5)
    s = state(0.0, Q0 + np.array([0.0, -0.2, 0.0, 0.0, 0.0]))  # leaning back: PD pulls forward
    base = ident.step(s)
    assert base.zmp_model[0] < -0.05  # behind the heel under plain ID
    cmd = apc.step(s)
    assert cmd.projection_active and cmd.status == "projected"
    assert cmd.violated_edges == (3,)  # x_min
    assert cmd.zmp_model[0] == pytest.approx(-0.05, abs=1e-9)
    assert -0.05 <= cmd.zmp_model[1] <= 0.05
    assert not np.array_equal(cmd.tau, base.tau)
    # the projection is orthogonal: the change is along the plane's normal
    apc.model.update(s.q, s.v)
    zmap = ZmpMap(*apc.model.ground_reaction_affine())
    w, _ = zmap.edge_plane(np.array([-1.0, 0.0]), 0.05)
    delta = cmd.a_applied - cmd.a_desired
    np.testing.assert_allclose(delta, (delta @ w) / (w @ w) * w, atol=1e-9)
    assert apc.counters.activations == 1


def test_two_edges_at_a_corner() -> None:
    apc, ident = controllers(effort_limits=(100.0,) * 5)
    s = state(0.0, Q0 + np.array([0.2, -0.2, 0.0, 0.0, 0.0]))
    base = ident.step(s)
    assert base.zmp_model[0] < -0.05 and base.zmp_model[1] < -0.05
    cmd = apc.step(s)
    assert cmd.violated_edges == (0, 3)  # y_min and x_min: the corner
    np.testing.assert_allclose(cmd.zmp_model, [-0.05, -0.05], atol=1e-9)


def test_margin_shrinks_the_polygon() -> None:
    apc = ApcController(ControllerConfig(support_margin=0.01, effort_limits=(100.0,) * 5))
    np.testing.assert_allclose(apc.polygon.vertices[1], [0.09, -0.04])
    cmd = apc.step(state(0.0, Q0 + np.array([0.0, -0.18, 0.0, 0.0, 0.0])))
    assert cmd.projection_active
    assert cmd.zmp_model[0] == pytest.approx(-0.04, abs=1e-9)


def test_saturation_is_reported_and_the_model_zmp_is_of_the_clamped_torque() -> None:
    ctrl = ApcController(ControllerConfig(mode="id"))
    s = state(0.0, Q0 + np.array([0.0, 0.4, 0.0, 0.0, 0.0]))
    cmd = ctrl.step(s)
    assert cmd.saturated.any()
    assert np.all(np.abs(cmd.tau) <= 2.0)
    np.testing.assert_array_equal(np.abs(cmd.tau[cmd.saturated]), 2.0)
    assert ctrl.counters.saturations == 1
    model = ctrl.model
    model.update(s.q, s.v)
    a_real = model.qdd_from_tau(cmd.tau)
    np.testing.assert_allclose(model.tau(a_real), cmd.tau, atol=1e-12)
    np.testing.assert_allclose(cmd.zmp_model, zmp_from_wrench(model.ground_reaction(a_real), 1.0))


@pytest.mark.parametrize(
    ("bad", "why"),
    [
        (state(0.0, [np.nan, 0.2, -0.4, 0.2, 0.0]), "nonfinite_state"),
        (state(0.0, Q0, [0.0, np.inf, 0.0, 0.0, 0.0]), "nonfinite_state"),
        (state(np.nan), "nonfinite_state"),
        (RobotState(0.0, np.zeros(3), np.zeros(5), STANDING), "bad_shape"),
        (RobotState(0.0, None, None, None), "bad_shape"),  # type: ignore[arg-type]
        (RobotState(0.0, Q0, np.zeros(5), None, None), "ok"),  # no wrench: no measured ZMP
    ],
)
def test_bad_input_gives_a_finite_safe_command(bad: RobotState, why: str) -> None:
    ctrl = ApcController()
    cmd = ctrl.step(bad)
    if why == "ok":
        assert cmd.status == "ok" and np.all(np.isnan(cmd.zmp_measured))
        return
    assert cmd.status == f"fallback:{why}"
    assert cmd.tau.shape == (5,) and np.all(np.isfinite(cmd.tau))
    assert np.all(np.abs(cmd.tau) <= 2.0)
    assert not cmd.projection_active
    assert ctrl.counters.fallbacks == 1 and ctrl.counters.last_fallback == why
    good = ctrl.step(state(0.0))  # recovers on the next good state
    assert good.status == "ok"


def test_safe_command_is_gravity_and_damping_when_the_state_is_finite(monkeypatch) -> None:
    ctrl = ApcController()

    def broken(*_args) -> None:
        raise FloatingPointError("boom")

    monkeypatch.setattr(ctrl.model, "update", broken)
    v = np.array([0.0, 0.01, 0.0, 0.0, 0.0])
    cmd = ctrl.step(state(0.0, Q0, v))
    assert cmd.status == "fallback:exception:FloatingPointError"
    pm = ctrl.model.model
    expected = pin.rnea(pm, pm.createData(), Q0, np.zeros(5), -20.0 * v)
    np.testing.assert_allclose(cmd.tau, np.clip(expected, -2, 2), atol=1e-12)


def test_measured_zmp_from_the_ankle_sensor() -> None:
    """Same ZMP from a sensor reading synthesised by RNEA as from the ground wrench."""
    foot = ApcController(ControllerConfig(zmp_source="foot_wrench"))
    ankle = ApcController(ControllerConfig(zmp_source="ankle_sensor"), model=foot.model)
    pm = foot.model.model
    data = pm.createData()
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = Q0 + rng.normal(scale=0.05, size=5)
        v, a = rng.normal(size=5), rng.normal(size=5)
        pin.rnea(pm, data, q, v, a)
        f = data.f[1]
        reading = np.concatenate([f.linear, f.angular])
        foot.model.update(q, v)
        ground = foot.model.ground_reaction(a)
        s = RobotState(0.0, q, v, ground, reading)
        np.testing.assert_allclose(
            ankle.step(s).zmp_measured, foot.step(s).zmp_measured, atol=1e-12
        )
    missing = ankle.step(RobotState(0.0, Q0, np.zeros(5), STANDING))
    assert np.all(np.isnan(missing.zmp_measured)) and missing.status == "ok"


def test_no_contact_gives_nan_measured_zmp() -> None:
    cmd = ApcController().step(state(0.0, wrench=np.zeros(6)))
    assert np.all(np.isnan(cmd.zmp_measured))
    assert np.all(np.isfinite(cmd.zmp_model))


def _finite_within_limits(cmd, limit: float = 2.0) -> None:
    assert cmd.tau.shape == (5,) and np.all(np.isfinite(cmd.tau))
    assert np.all(np.abs(cmd.tau) <= limit)


def test_model_normal_force_below_the_minimum_gives_an_unprojected_finite_command() -> None:
    """Fast joints on a straight leg make the model's normal force of the PD acceleration
    negative (the COM would accelerate down faster than g): no ZMP, so nothing to project."""
    ctrl = ApcController()
    s = state(1.0, np.zeros(5), [0.0, 10.0, -20.0, 10.0, 0.0])
    ctrl.model.update(s.q, s.v)
    zmap = ZmpMap(*ctrl.model.ground_reaction_affine())
    cmd = ctrl.step(s)
    assert zmap.zmp(cmd.a_desired) is None  # the normal force is below min_normal_force
    assert cmd.status == "low_normal_force" and not cmd.projection_active
    assert np.all(np.isnan(cmd.zmp_model))
    _finite_within_limits(cmd)
    assert ctrl.counters.low_normal_force == 1 and ctrl.counters.fallbacks == 0


def test_dependent_zmp_planes_inside_the_controller_are_projected_without_nan(monkeypatch):
    """At a corner two edges are violated; if their ZMP-planes are the same plane (dependent
    normals) the projection uses one, says so in the status and counts it."""
    apc = ApcController(ControllerConfig(effort_limits=(100.0,) * 5))
    s = state(0.0, Q0 + np.array([0.2, -0.2, 0.0, 0.0, 0.0]))  # beyond the x_min/y_min corner
    original = apc._zmap.edge_plane
    first: list = []

    def same_plane(normal, offset):
        if not first:
            first.append(original(normal, offset))
        return first[0]

    monkeypatch.setattr(apc._zmap, "edge_plane", same_plane)
    cmd = apc.step(s)
    assert cmd.violated_edges == (0, 3) and cmd.status == "projected:degenerate"
    _finite_within_limits(cmd, 100.0)
    assert np.all(np.isfinite(cmd.a_applied))
    assert apc.counters.degenerate_projections == 1 and apc.counters.activations == 1

    # A vanishing plane normal (the model ZMP does not depend on q_ddot): no NaN either.
    monkeypatch.setattr(apc._zmap, "edge_plane", lambda normal, offset: (np.zeros(5), 1.0))
    cmd = apc.step(s)
    assert cmd.status == "projected:degenerate"
    _finite_within_limits(cmd, 100.0)
    assert apc.counters.degenerate_projections == 2


@pytest.mark.parametrize("method", ["orthogonal", "scaled", "inertia_weighted", "qp"])
def test_singular_and_extreme_states_give_finite_commands_within_limits(method: str) -> None:
    """A straight leg (the knee at its limit: a kinematic singularity), states far from the
    reference, fast joints: every command is finite and within the limits, each fallback or
    low normal force counted."""
    ctrl = ApcController(ControllerConfig(apc_method=method))
    rng = np.random.default_rng(2)
    states = [state(1.0, np.zeros(5)), state(2.5, np.zeros(5), [0.0, 5.0, 0.0, -5.0, 0.0])]
    for _ in range(400):
        q = rng.uniform(-1.5, 1.5, 5)
        q[2] = rng.uniform(-2.3, 0.0)
        v = rng.normal(scale=float(rng.choice([0.1, 5.0, 30.0])), size=5)
        states.append(state(float(rng.uniform(0.0, 10.0)), q, v))
    statuses = set()
    for s in states:
        cmd = ctrl.step(s)
        _finite_within_limits(cmd)
        statuses.add(cmd.status.split(":")[0])
    assert statuses <= {"ok", "projected", "low_normal_force"}, statuses
    c = ctrl.counters
    assert c.steps == len(states) and c.fallbacks == 0
    assert c.low_normal_force > 0 and c.activations > 0


def test_set_mode_and_reconfigure() -> None:
    ctrl = ApcController()
    ctrl.set_mode("id")
    assert ctrl.mode == "id"
    with pytest.raises(ConfigError, match="mode='walk'"):
        ctrl.set_mode("walk")
    with pytest.raises(ConfigError, match="joints cannot change"):
        ctrl.reconfigure(
            ControllerConfig(
                joints=("a", "b"),
                kp=1.0,
                kd=1.0,
                effort_limits=1.0,
                squat_joints=(),
                squat_ratios=(),
            )
        )
    ctrl.step(state())
    ctrl.reset()
    assert ctrl.counters.steps == 0


def test_config_validation_names_field_value_and_bound() -> None:
    with pytest.raises(ConfigError, match=r"kp\[2\]=-1.0 must be > 0"):
        ControllerConfig(kp=(50.0, 50.0, -1.0, 50.0, 50.0))
    with pytest.raises(ConfigError, match="kd has 2 values, must have 5"):
        ControllerConfig(kd=(1.0, 2.0))
    with pytest.raises(ConfigError, match=r"effort_limits\[0\]=nan must be finite"):
        ControllerConfig(effort_limits=(float("nan"),) * 5)
    with pytest.raises(ConfigError, match="mode='walk' must be one of"):
        ControllerConfig(mode="walk")
    with pytest.raises(ConfigError, match="apc_method='newton' must be one of"):
        ControllerConfig(apc_method="newton")
    with pytest.raises(ConfigError, match="zmp_source"):
        ControllerConfig(zmp_source="imu")
    with pytest.raises(ConfigError, match="support_margin=0.06.*leaves nothing"):
        ControllerConfig(support_margin=0.06)
    with pytest.raises(ConfigError, match="counter-clockwise"):
        ControllerConfig(support_polygon=(0, 0, 0, 1, 1, 1, 1, 0))
    with pytest.raises(ConfigError, match="min_normal_force=0.0 must be > 0"):
        ControllerConfig(min_normal_force=0.0)
    with pytest.raises(ConfigError, match="squat_period=-1.0 must be > 0"):
        ControllerConfig(squat_period=-1.0)
    with pytest.raises(ConfigError, match="squat_joints.*elbow"):
        ControllerConfig(squat_joints=("elbow",), squat_ratios=(1.0,))
    with pytest.raises(ConfigError, match="hold_pose has 2 values"):
        ControllerConfig(hold_pose=(0.0, 0.0))
    with pytest.raises(ConfigError, match="not a file"):
        ControllerConfig(urdf_path="/nonexistent.urdf")
    assert ControllerConfig(kp=30.0).kp == (30.0,) * 5  # one number for every joint
    with pytest.raises(FrameNotFoundError, match="valid names"):
        ApcController(ControllerConfig(ankle_sensor_joint="wrist"))


def test_hold_trajectory_defaults_to_the_squat_start() -> None:
    ctrl = ApcController(ControllerConfig(trajectory="hold"))
    cmd = ctrl.step(state(3.0))
    np.testing.assert_allclose(cmd.q_ref, Q0)
    np.testing.assert_array_equal(cmd.v_ref, 0.0)


def test_one_step_costs_tens_of_microseconds() -> None:
    ctrl = ApcController()
    states = near_reference_states(1500, seed=4)
    durations = []
    for s in states:
        t0 = time.perf_counter()
        ctrl.step(s)
        durations.append(time.perf_counter() - t0)
    p50, p99 = np.percentile(np.array(durations[300:]) * 1e6, [50, 99])
    print(f"step: p50 {p50:.1f} us, p99 {p99:.1f} us")
    assert p50 < 1000.0  # loose: guards against an accidental 10x, not a benchmark


def test_the_step_command_is_the_frozen_dataclass_field_for_field() -> None:
    # The step builds its Command without the dataclass __init__ (controller._command): it must
    # stay the same object a Command(...) call gives, with every field and still frozen.
    assert not hasattr(Command, "__post_init__")  # _command would skip it
    cmd = ApcController().step(state(0.3, v=np.full(5, 0.1)))
    names = [f.name for f in dataclasses.fields(Command)]
    assert list(vars(cmd)) == names
    values = [getattr(cmd, name) for name in names]
    twin = Command(*values)
    assert type(cmd) is Command and vars(twin).keys() == vars(cmd).keys()
    for name in names:
        assert getattr(twin, name) is getattr(cmd, name)
    assert vars(_command(*values)) == vars(twin)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cmd.tau = np.zeros(5)  # type: ignore[misc]
    assert dataclasses.replace(cmd, status="x").status == "x"
