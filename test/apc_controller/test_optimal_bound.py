"""The optimal push bound: its model against the package's, its solutions played in PyBullet."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("crocoddyl")
pytest.importorskip("mim_solvers")

from apc_controller.controller_config import ControllerConfig  # noqa: E402
from apc_controller.optimal_bound import (  # noqa: E402
    OcpSolution,
    OptimalBoundConfig,
    PushOcp,
    largest_feasible_push,
    prepush_state,
    replay,
    sole_rectangle,
)
from apc_controller.sweep.trial import force_vector  # noqa: E402
from msg_tools.errors import ConfigError  # noqa: E402
from sim_bridge.simulator import SimConfig  # noqa: E402

#: A shorter horizon than the bound's (0.5 s after the push): these pushes settle well within it.
FAST = OptimalBoundConfig(recovery=0.5, max_iterations=60)
PUSH_TIME = 1.0  # [s]: the map's "start" phase


@pytest.fixture(scope="module")
def start():
    """(controller config, pre-push state) at t = 1 s of the paper's squat."""
    config = ControllerConfig()
    sim, prepush = prepush_state(SimConfig(), config, PUSH_TIME)
    sim.close()
    return config, prepush


def test_contact_dynamics_match_the_leg_model(start):
    """The problem's free-flyer model with the sole held equals the package's fixed-foot
    LegModel: same joint accelerations for the same torques, and its contact force is the
    LegModel's ground reaction (moments at the sole origin)."""
    import crocoddyl

    config, prepush = start
    ocp = PushOcp(prepush, config, FAST)
    leg = config.make_model()
    rng = np.random.default_rng(3)
    problem = ocp.problem(np.zeros(3))
    model, data = problem.runningModels[0], problem.runningDatas[0]
    for _ in range(5):
        q = prepush.observation.q + rng.uniform(-0.2, 0.2, 5)
        v = rng.uniform(-1.0, 1.0, 5)
        tau = rng.uniform(-2.0, 2.0, 5)
        x = ocp.x0.copy()
        x[:7] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]  # the sole is the world, as LegModel has it
        x[7:12], x[-5:] = q, v
        x[12:18] = 0.0
        model.differential.calc(data.differential, x, tau)
        qdd = np.asarray(data.differential.xout)[6:]
        leg.update(q, v)
        expected = leg.qdd_from_tau(tau)
        np.testing.assert_allclose(qdd, expected, rtol=1e-8, atol=1e-8)
        f = data.differential.multibody.contacts.contacts["sole"].f
        wrench = np.concatenate([f.linear, f.angular + np.cross(ocp.sole_centre, f.linear)])
        np.testing.assert_allclose(wrench, leg.ground_reaction(expected), rtol=1e-7, atol=1e-7)
        # the foot does not move: the contact holds it
        np.testing.assert_allclose(np.asarray(data.differential.xout)[:6], 0.0, atol=1e-8)
    assert isinstance(model.differential, crocoddyl.DifferentialActionModelContactFwdDynamics)


def test_push_derivatives_match_finite_differences(start):
    """The pushed nodes' dynamics derivatives (the push's J(q)ᵀF differentiated here) agree
    with crocoddyl's own finite differences of the whole node."""
    import crocoddyl

    config, prepush = start
    ocp = PushOcp(prepush, config, FAST)
    problem = ocp.problem(force_vector(30.0, 8.0))
    model = problem.runningModels[0].differential
    numdiff = crocoddyl.DifferentialActionModelNumDiff(model, False)
    d, dn = model.createData(), numdiff.createData()
    x = ocp.x0.copy()
    x[-5:] = [0.3, -0.5, 0.8, -0.2, 0.1]
    u = np.array([0.1, -0.4, 0.9, 0.3, -0.2])
    model.calc(d, x, u)
    model.calcDiff(d, x, u)
    numdiff.calc(dn, x, u)
    numdiff.calcDiff(dn, x, u)
    np.testing.assert_allclose(d.Fx, dn.Fx, rtol=1e-3, atol=2e-3)
    np.testing.assert_allclose(d.Fu, dn.Fu, rtol=1e-3, atol=1e-4)


def test_a_small_push_is_feasible_and_its_solution_stays_up_in_pybullet(start):
    """3 N sideways: the problem finds torques within the limits and a ground wrench with the
    centre of pressure inside the sole; played in PyBullet (the solution's torques corrected by
    its own gains) the robot stays up, the foot flat, and ends near the squat."""
    config, prepush = start
    ocp = PushOcp(prepush, config, FAST)
    solution = ocp.solve(force_vector(90.0, 3.0))
    assert solution.feasible, (solution.constraint, solution.gap, solution.iterations)
    assert np.abs(solution.us).max() <= 2.0 + 1e-3
    wrench = ocp.ground_wrench(solution)
    assert wrench[:, 2].min() >= FAST.min_normal_force - 1e-3
    cop_x, cop_y = -wrench[:, 4] / wrench[:, 2], wrench[:, 3] / wrench[:, 2]
    centre, size = sole_rectangle(config)
    assert np.all(np.abs(cop_x - centre[0]) <= size[0] / 2 + 1e-4)
    assert np.all(np.abs(cop_y - centre[1]) <= size[1] / 2 + 1e-4)
    sim, again = prepush_state(SimConfig(), config, PUSH_TIME)
    try:
        seen, _ = replay(sim, again, ocp, solution)
    finally:
        sim.close()
    tilt = max(o.foot_tilt for o in seen)
    assert math.degrees(tilt) < 2.0 and not any(o.fallen for o in seen)
    q_ref, _, _ = again.trajectory.sample(seen[-1].time)
    assert np.abs(seen[-1].q - q_ref).max() < 0.1


def test_a_push_beyond_any_capture_is_infeasible_and_its_best_try_falls(start):
    """30 N for 0.125 s at the trunk: an impulse of 3.75 N·s that moves the capture point of a
    3 kg robot ~0.17 m, beyond the sole: no torques keep the foot flat; the solver's best
    iterate, played in PyBullet, falls."""
    config, prepush = start
    ocp = PushOcp(prepush, config, replace(FAST, max_iterations=20))
    solution = ocp.solve(force_vector(0.0, 30.0))
    assert not solution.feasible
    sim, again = prepush_state(SimConfig(), config, PUSH_TIME)
    try:
        seen, _ = replay(sim, again, ocp, solution)
    finally:
        sim.close()
    assert any(o.fallen for o in seen) or math.degrees(max(o.foot_tilt for o in seen)) > 5.0


def _fake(limit: float):
    """A solve that is feasible up to ``limit`` [N]: the continuation's logic alone."""
    def solve(force: float, warm: object) -> OcpSolution:
        return OcpSolution(np.array([force, 0.0, 0.0]), force <= limit, np.zeros((1, 1)),
                           np.zeros((1, 1)), np.zeros((1, 1, 1)), 0.0, 0.0, 1, 0.0)
    return solve


@pytest.mark.parametrize("limit", [0.5, 3.0, 7.6, 12.25])
def test_the_continuation_finds_the_limit_to_the_resolution(limit):
    config = OptimalBoundConfig(coarse_step=1.0, resolution=0.25, max_force=20.0)
    result = largest_feasible_push(_fake(limit), config)
    assert result.largest <= limit < result.first_failed
    assert result.first_failed - result.largest == pytest.approx(0.25)
    best = 0.0
    for force, feasible, _, _ in result.attempts:  # each solve starts from a smaller feasible push
        assert force > best
        best = force if feasible else best


def test_bad_settings_are_refused_with_the_field():
    with pytest.raises(ConfigError, match="node_dt"):
        OptimalBoundConfig(node_dt=0.0)
    with pytest.raises(ConfigError, match="resolution"):
        OptimalBoundConfig(coarse_step=0.5, resolution=1.0)
    with pytest.raises(ConfigError, match="whole number"):
        OptimalBoundConfig(node_dt=0.01).push_nodes(0.125)
    with pytest.raises(ConfigError, match="rectangle"):
        sole_rectangle(ControllerConfig(support_polygon=(0.0, 0.0, 0.1, 0.0, 0.0, 0.1)))
