"""The balance MPC (``balance='mpc'``): its push estimate against the simulator's push, its plan
against its own constraints, and the robot it keeps up where the paper's controller falls."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("crocoddyl")
pytest.importorskip("mim_solvers")

from apc_controller.balance_mpc import BalanceMpcConfig, PushEstimator  # noqa: E402
from apc_controller.controller import ApcController  # noqa: E402
from apc_controller.controller_config import ControllerConfig  # noqa: E402
from apc_controller.loop import closed_loop, run_offline  # noqa: E402
from apc_controller.survival import SurvivalConfig, survives  # noqa: E402
from msg_tools.errors import ConfigError  # noqa: E402
from sim_bridge.push import Push  # noqa: E402
from sim_bridge.simulator import SimConfig, Simulator  # noqa: E402

SIM = SimConfig(max_push_force=200.0)
MPC = ControllerConfig(balance="mpc")
SIDEWAYS = Push("trunk", (0.0, 7.75, 0.0), (0.0, 0.0, 0.0), 1.0, 0.125)  # start of the squat


def test_the_push_estimate_is_the_simulators_push_one_step_late():
    """F = m c̈ - f_ground - m g from the COM of the last three states and the measured ground
    force: the push the simulator applies, to 0.05 N, on every step but the two where the push
    starts and ends (the estimate is of the step that led to the state)."""
    config = ControllerConfig()
    estimator = PushEstimator(config)
    controller = ApcController(config)
    push = Push("trunk", (3.0, -2.0, 0.0), (0.0, 0.0, 0.0), 0.5, 0.125)
    with Simulator(SIM) as sim:
        obs = sim.reset()
        sim.add_push(push)
        errors, estimates = [], []
        for k in range(800):
            t = k * sim.dt
            f = estimator.update(t, obs.foot_position, obs.foot_orientation, obs.q,
                                 obs.foot_wrench).copy()  # fmt: skip
            cmd = controller.step(_state(t, obs))
            if k >= 2:  # three states seen
                errors.append(np.abs(f - obs.push_force).max())
                estimates.append(f)
            obs = sim.step(cmd.tau)
    errors = np.array(errors)
    assert np.sum(errors > 0.05) <= 2, np.flatnonzero(errors > 0.05)
    assert np.max(np.linalg.norm(estimates, axis=1)) == pytest.approx(np.hypot(3.0, 2.0), abs=0.05)


def _state(t, obs):
    from apc_controller.controller import RobotState

    return RobotState(t, obs.q, obs.v, obs.foot_wrench, obs.ankle_wrench, obs.foot_position,
                      obs.foot_orientation)  # fmt: skip


def test_the_mpc_keeps_up_a_push_the_papers_controller_falls_from():
    """7.75 N sideways at the start of the squat (the paper's controller survives at most 7.5 N
    there; the LIP bound is 9.05 N and the optimal one 8.50 N): the orthogonal projection falls,
    the MPC takes over at the push, keeps the foot within 2° and hands back on the squat."""
    survival = SurvivalConfig(sim_fall_tilt_deg=SIM.fall_tilt_deg)
    duration = 3.2
    plain = run_offline(SIM, ControllerConfig(), [SIDEWAYS], duration)
    assert not survives(plain, SIDEWAYS, survival).survived
    controller = ApcController(MPC)
    with Simulator(SIM) as sim:
        obs = sim.reset()
        sim.add_push(SIDEWAYS)
        rows, _ = closed_loop(sim, controller, obs, int(round(duration / sim.dt)))
    from apc_controller.loop import OfflineLog

    log = OfflineLog(mode="apc", dt=SIM.time_step, counters=controller.counters, **rows)
    verdict = survives(log, SIDEWAYS, survival)
    assert verdict.survived and verdict.max_tilt_deg < 2.0, verdict
    status = np.asarray(log.status)
    engaged = np.flatnonzero(status == "balance:mpc")
    assert engaged[0] in (1001, 1002, 1003)  # the push measured within 3 steps
    assert status[-1] != "balance:mpc"  # handed back to the paper's controller
    c = controller.balance.counters
    assert c.engagements == 1 and c.failed_solves == 0 and c.replans >= 50
    assert np.all(np.abs(log.tau) <= 2.0 + 1e-12)


def _mpc_log(balance_config, push, duration, plans=None):
    """The offline run with the MPC; ``plans``: a list that gets, for every plan, the planned
    centre of pressure (nodes, 2) [m] of its first 0.1 s (computed from its problem) and the
    plan's constraint violation."""
    from apc_controller.loop import OfflineLog

    controller = ApcController(MPC, balance_config=balance_config)
    seen: list[object] = []

    def watch(obs) -> bool:
        mpc = controller.balance
        new = not seen or mpc.last_problem is not seen[0]
        if plans is not None and mpc.plan is not None and new:
            seen[:] = [mpc.last_problem]
            plans.append((_planned_cops(mpc), mpc.last_norms[0]))
        return False

    with Simulator(SIM) as sim:
        obs = sim.reset()
        sim.add_push(push)
        rows, _ = closed_loop(sim, controller, obs, int(round(duration / sim.dt)), stop=watch)
    log = OfflineLog(mode="apc", dt=SIM.time_step, counters=controller.counters, **rows)
    return log, controller


def _planned_cops(mpc) -> np.ndarray:
    _, xs, us, _ = mpc.plan
    problem = mpc.last_problem
    problem.calc(list(xs), list(us))
    out = []
    for data in problem.runningDatas[:10]:
        w = mpc.leg.ground_wrench(data)
        out.append(np.array([-w[4], w[3]]) / w[2])
    return np.array(out)


def test_a_planner_beside_the_loop_must_answer_the_push_at_once_and_may_be_late_after():
    """The same 7.75 N as above with the plans delayed in sim time (a planner beside the loop):
    later plans 50 ms late keep the robot up (the plan in use answers meanwhile); the first plan
    of the push 30 ms late lets it fall (the paper's command answers until it comes)."""
    survival = SurvivalConfig(sim_fall_tilt_deg=SIM.fall_tilt_deg)
    log, controller = _mpc_log(BalanceMpcConfig(plan_delay=0.05), SIDEWAYS, 3.2)
    verdict = survives(log, SIDEWAYS, survival)
    assert verdict.survived and verdict.max_tilt_deg < 2.0, verdict
    c = controller.balance.counters
    assert c.failed_solves == 0 and 20 <= c.replans <= 60  # one plan in flight: every 50 ms
    status = np.asarray(log.status)
    assert np.flatnonzero(status == "balance:mpc")[0] in (1001, 1002, 1003)  # the first at once
    log, controller = _mpc_log(BalanceMpcConfig(first_plan_delay=0.03), SIDEWAYS, 2.2)
    verdict = survives(log, SIDEWAYS, survival)
    assert not verdict.survived and verdict.max_tilt_deg > SIM.fall_tilt_deg, verdict
    status = np.asarray(log.status)
    first = np.flatnonzero(status == "balance:mpc")[0]
    assert first - np.flatnonzero(np.asarray(log.t) >= 1.0)[0] in range(30, 34)  # 30 ms later


def test_a_plan_keeps_its_constraints():
    """The plan 40 ms into a push: every node's torques within the limits, normal force >= the
    minimum, the centre of pressure inside the sole and, for a push this far below the limit,
    inside its ``cop_scale`` margin too (a cost), friction inside the pyramid."""
    config = BalanceMpcConfig()
    controller = ApcController(MPC)
    with Simulator(SIM) as sim:
        obs = sim.reset()
        sim.add_push(replace(SIDEWAYS, force=(0.0, 5.0, 0.0)))
        closed_loop(sim, controller, obs, 1040)
    mpc = controller.balance
    assert mpc.engaged and mpc.plan is not None
    constraint, gap = mpc.last_norms
    assert constraint < 1e-6 and gap < 1e-2  # two SQP iterations a replan: nearly converged
    _, xs, us, _ = mpc.plan
    problem = mpc.last_problem
    problem.calc(list(xs), list(us))
    leg = mpc.leg
    margin = config.cop_scale * leg.size / 2.0
    for u, data in zip(us, problem.runningDatas, strict=True):
        w = leg.ground_wrench(data)
        fz = w[2]
        cop = np.array([-w[4], w[3]]) / fz
        centre = leg.sole_centre[:2]
        assert np.all(np.abs(u) <= leg.effort + 1e-3)
        assert fz >= config.min_normal_force - 1e-3
        assert np.all(np.abs(cop - centre) <= margin + 1e-3), (cop, centre, margin)
        assert max(abs(w[0]), abs(w[1])) <= MPC.friction_coefficient * fz + 1e-3


def test_the_margin_is_a_cost_and_the_sole_a_constraint():
    """10.25 N backwards at the start of the squat (0.91 of the optimal bound, 11.25 N): with
    the ``cop_scale`` margin a hard constraint the plans turn infeasible once the push has
    taken the robot where only the whole sole holds it, and it is lost (a link but the foot
    touches the ground); with the margin a cost the robot stays up, the foot within 2°, and
    the plans' centre of pressure goes past the margin but not past the sole."""
    back = Push("trunk", (-10.25, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0, 0.125)
    survival = SurvivalConfig(sim_fall_tilt_deg=SIM.fall_tilt_deg)
    hard, _ = _mpc_log(BalanceMpcConfig(cop_margin_weight=0.0), back, 3.2)
    verdict = survives(hard, back, survival)
    assert not verdict.survived, verdict
    config = BalanceMpcConfig()
    assert config.cop_margin_weight > 0.0
    cops: list[tuple[np.ndarray, float]] = []
    soft, controller = _mpc_log(config, back, 3.2, plans=cops)
    verdict = survives(soft, back, survival)
    assert verdict.survived and verdict.max_tilt_deg < 2.0, verdict
    leg = controller.balance.leg
    # The plans that converged, from their second node: the first starts from the measured
    # state, whose foot velocity the contact's stabilisation must absorb (there, once in 220
    # plans, 1.3 mm past the edge with a violation reported as 0).
    kept = [cop[1:] for cop, violation in cops if violation < 1e-3]
    assert len(kept) >= len(cops) // 2, (len(kept), len(cops))
    offset = np.abs(np.concatenate(kept) - leg.sole_centre[:2])
    assert np.all(offset <= leg.size / 2.0 + 1e-3)  # the sole: a constraint
    assert np.any(offset > config.cop_scale * leg.size / 2.0 + 1e-3)  # the margin: used


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"horizon": 0.105}, "horizon=0.105 s must be a whole number"),
        ({"cop_scale": 1.5}, "cop_scale=1.5 must be <= 1"),
        ({"cop_scale": 0.0}, "cop_scale=0.0 must be > 0"),
        ({"cop_margin_weight": -1.0}, "cop_margin_weight=-1.0 must be >= 0"),
        ({"iterations": 0}, "iterations=0 must be an integer >= 1"),
        ({"engage_force": float("nan")}, "engage_force=nan must be a finite number"),
        ({"push_lookahead": -0.01}, "push_lookahead=-0.01 must be >= 0"),
        ({"plan_delay": -0.05}, "plan_delay=-0.05 must be >= 0"),
        ({"push_offset": (0.0, 0.0)}, "push_offset=(0.0, 0.0) must be 3 finite numbers"),
    ],
)
def test_bad_settings_are_refused_with_the_field(changes, words):
    with pytest.raises(ConfigError, match=words.replace("(", r"\(").replace(")", r"\)")):
        BalanceMpcConfig(**changes)


def test_an_unknown_balance_method_is_refused():
    with pytest.raises(ConfigError, match=r"balance='newton' must be one of \['none', 'mpc'\]"):
        ControllerConfig(balance="newton")


def test_a_run_time_switch_of_the_projection_keeps_the_push_being_handled():
    """``set_mode`` or another projection keep the MPC (and a push it handles); a change of
    what it plans with (the limits, the squat) builds a new one; ``none`` drops it."""
    controller = ApcController(MPC)
    mpc = controller.balance
    controller.set_mode("id")
    controller.reconfigure(replace(controller.config, apc_method="qp", kp=40.0))
    assert controller.balance is mpc
    controller.reconfigure(replace(controller.config, effort_limits=3.0))
    assert controller.balance is not mpc and controller.balance is not None
    controller.reconfigure(replace(controller.config, balance="none"))
    assert controller.balance is None


def test_a_state_without_the_foot_pose_gets_the_papers_command_counted():
    from apc_controller.controller import RobotState

    controller = ApcController(MPC)
    state = RobotState(0.0, np.array([0.0, 0.2, -0.4, 0.2, 0.0]), np.zeros(5),
                       np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.0]))  # fmt: skip
    cmd = controller.step(state)
    assert cmd.status != "balance:mpc" and np.all(np.isfinite(cmd.tau))
    assert controller.balance.counters.missing_pose == 1
