"""The disturbance estimate: the filter on synthetic data, resets, and closed loops with and
without a push (ZMP tracking over the push window, first activation)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apc_controller.controller import ApcController, RobotState
from apc_controller.controller_config import ControllerConfig
from apc_controller.controller_params import config_from_params, config_to_params
from apc_controller.disturbance import DisturbanceEstimator
from apc_controller.loop import OfflineLog, run_offline
from apc_controller.model import LegModel
from sim_bridge.push import Push
from sim_bridge.simulator import SimConfig, Simulator

N = 5
DT = 0.001
Q0 = np.array([0.0, 0.2, -0.4, 0.2, 0.0])
SETTLE = 0.1  # [s] PyBullet's contact settles after reset; the estimate sees it (< 6 N)
PUSH_START, PUSH_DURATION = 1.5, 0.125  # [s]
MODEL = LegModel()


def synthetic_run(
    d_true: np.ndarray, reference: str, steps: int, cutoff: float = 20.0, seed: int = 0
) -> tuple[DisturbanceEstimator, list[np.ndarray]]:
    """A leg moving with random accelerations; the 'measured' wrench of observation k is the
    model's ground reaction of step k-1 plus d_true (the loop's convention)."""
    rng = np.random.default_rng(seed)
    est = DisturbanceEstimator(N, cutoff, reference)
    q, v = Q0.copy(), np.zeros(N)
    wrench = None
    history = []
    for k in range(steps):
        t = k * DT
        history.append(est.update(t, v, wrench).copy())
        MODEL.update(q, v)
        A, b = MODEL.ground_reaction_affine()
        qdd = rng.normal(scale=2.0, size=N)
        est.remember(t, v, A, b, qdd)
        wrench = A @ qdd + b + d_true  # the contact force of this step, observed next
        q, v = q + DT * (v + DT * qdd), v + DT * qdd  # PyBullet's semi-implicit Euler
    return est, history


@settings(max_examples=20, deadline=None)
@given(
    d=st.lists(st.floats(-10.0, 10.0), min_size=6, max_size=6),
    reference=st.sampled_from(["commanded", "measured"]),
)
def test_converges_to_a_constant_external_wrench(d, reference) -> None:
    d_true = np.array(d)
    est, _ = synthetic_run(d_true, reference, 400)
    # 400 steps at 20 Hz: (1 - α)^399 ~ 1e-22 of the step is left
    np.testing.assert_allclose(est.estimate, d_true, atol=1e-9 * max(1.0, np.abs(d_true).max()))


def test_first_order_step_response_at_the_cutoff() -> None:
    """Exact for a step: after t the estimate covers 1 - exp(-2π f_c t) of it."""
    d_true = np.array([1.0, -2.0, 3.0, 0.1, -0.2, 0.05])
    for cutoff in (5.0, 20.0, 100.0):
        _, history = synthetic_run(d_true, "commanded", 200, cutoff)
        for k in (2, 10, 50, 199):
            # observation k has had k updates (observation 1 is the first to compare, with
            # step 0): the step has been seen for k * dt
            t = k * DT
            expected = d_true * (1.0 - math.exp(-2.0 * math.pi * cutoff * t))
            np.testing.assert_allclose(history[k], expected, rtol=1e-9, atol=1e-12)


def test_holds_without_contact_and_resets_on_time_jumps() -> None:
    est = DisturbanceEstimator(N, 20.0)
    MODEL.update(Q0, np.zeros(N))
    A, b = MODEL.ground_reaction_affine()
    zero = np.zeros(N)
    w = b + np.array([1.0, 0, 0, 0, 0, 0])
    est.remember(0.0, zero, A, b, zero)
    first = est.update(0.001, zero, w).copy()
    assert first[0] > 0.0 and est.updates == 1
    est.remember(0.001, zero, A, b, zero)
    no_contact = np.zeros(6)  # fz = 0 < min_normal_force
    np.testing.assert_array_equal(est.update(0.002, zero, no_contact), first)
    est.remember(0.002, zero, A, b, zero)
    np.testing.assert_array_equal(est.update(0.003, zero, None), first)  # missing: held
    est.remember(0.003, zero, A, b, zero)
    np.testing.assert_array_equal(est.update(0.004, zero, w * np.nan), first)  # NaN: held
    est.remember(0.004, zero, A, b, zero)
    resets = est.resets
    np.testing.assert_array_equal(est.update(0.002, zero, w), 0.0)  # time went back
    assert est.resets == resets + 1
    est.remember(0.002, zero, A, b, zero)
    est.update(0.003, zero, w)
    est.remember(0.003, zero, A, b, zero)
    np.testing.assert_array_equal(est.update(0.5, zero, w), 0.0)  # a gap > max_gap
    est.remember(0.5, zero, A, b, zero)
    est.update(0.501, zero, w)
    est.forget()  # e.g. a safe command was sent: the next step is not compared
    before = est.estimate.copy()
    np.testing.assert_array_equal(est.update(0.502, zero, w), before)
    with pytest.raises(ValueError, match="cutoff_hz"):
        DisturbanceEstimator(N, 0.0)
    with pytest.raises(ValueError, match="reference"):
        DisturbanceEstimator(N, 20.0, "predicted")


def test_controller_resets_the_estimate_and_reports_it() -> None:
    off = ApcController(ControllerConfig())
    assert off.disturbance_estimator is None
    s = RobotState(0.0, Q0, np.zeros(N), np.array([0.0, 0.0, 29.5, 0.0, -0.33, 0.0]))
    assert off.step(s).disturbance_estimate is None
    ctrl = ApcController(ControllerConfig(use_disturbance_estimate=True))
    assert np.array_equal(ctrl.step(s).disturbance_estimate, np.zeros(6))  # nothing to compare
    for k in range(1, 5):
        cmd = ctrl.step(RobotState(k * DT, Q0, np.zeros(N), s.foot_wrench + 2.0))
    assert np.all(cmd.disturbance_estimate != 0.0)
    ctrl.reset()
    assert np.array_equal(ctrl.disturbance_estimator.estimate, np.zeros(6))
    # reconfiguring the cutoff keeps the estimate; switching off drops the estimator
    for k in range(5):
        ctrl.step(RobotState(k * DT, Q0, np.zeros(N), s.foot_wrench + 2.0))
    kept = ctrl.disturbance_estimator.estimate.copy()
    from dataclasses import replace

    ctrl.reconfigure(replace(ctrl.config, estimate_cutoff_hz=5.0))
    np.testing.assert_array_equal(ctrl.disturbance_estimator.estimate, kept)
    ctrl.reconfigure(replace(ctrl.config, use_disturbance_estimate=False))
    assert ctrl.disturbance_estimator is None


def test_config_validates_the_estimate_parameters() -> None:
    from msg_tools.errors import ConfigError

    with pytest.raises(ConfigError, match="use_disturbance_estimate='yes' must be true or false"):
        ControllerConfig(use_disturbance_estimate="yes")
    with pytest.raises(ConfigError, match="estimate_cutoff_hz=0.0 must be > 0"):
        ControllerConfig(estimate_cutoff_hz=0.0)
    with pytest.raises(ConfigError, match="estimate_reference"):
        ControllerConfig(estimate_reference="guess")
    params = config_to_params(ControllerConfig(use_disturbance_estimate=True))
    assert params["apc.use_disturbance_estimate"] is True
    assert config_from_params(params).use_disturbance_estimate


# -- closed loop -----------------------------------------------------------------------------


def test_no_push_the_estimate_stays_near_zero_and_changes_nothing() -> None:
    """10 s of the paper's squat: after the contact settles the estimate is millinewtons, and
    with the projection never active the torques are those of the run without it."""
    on = ApcController(ControllerConfig(use_disturbance_estimate=True))
    off = ApcController(ControllerConfig(), model=on.model)
    d = []
    with Simulator(SimConfig()) as sim:
        obs = sim.reset()
        for _ in range(10_000):
            s = RobotState(obs.time, obs.q, obs.v, obs.foot_wrench)
            a, b = on.step(s), off.step(s)
            assert a.tau.tobytes() == b.tau.tobytes() and not a.projection_active
            d.append(a.disturbance_estimate)
            obs = sim.step(a.tau)
    d = np.array(d)
    late = np.arange(len(d)) * DT > SETTLE
    f, n = np.abs(d[late, :3]).max(), np.abs(d[late, 3:]).max()
    print(
        f"no push, after {SETTLE} s: max |d_f| {f * 1e3:.2f} mN, max |d_n| {n * 1e3:.3f} mN·m; "
        f"during the settle: max |d_f| {np.abs(d[~late, :3]).max():.2f} N"
    )
    assert f < 0.05 and n < 0.005


def push_run(estimate: bool, force, reference: str = "commanded") -> OfflineLog:
    push = Push("trunk", force, (0.0, 0.0, 0.0), PUSH_START, PUSH_DURATION)
    config = ControllerConfig(use_disturbance_estimate=estimate, estimate_reference=reference)
    return run_offline(SimConfig(), config, [push], PUSH_START + 1.0)


def zmp_rms_over_the_push(log: OfflineLog) -> float:
    """RMS [m] of model ZMP (prediction of step k) minus contact ZMP (reported at k+1)."""
    model, contact = log.zmp_pairs()
    t = log.t[:-1]
    window = (t >= PUSH_START) & (t < PUSH_START + PUSH_DURATION)
    e = model[window] - contact[window]
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def first_active(log: OfflineLog) -> float:
    t = log.t[log.active & (log.t >= PUSH_START)]
    return float(t[0]) if len(t) else math.inf


@pytest.fixture(scope="module")
def backward_push() -> dict[str, OfflineLog]:
    force = (-6.0, 0.0, 0.0)
    return {
        "off": push_run(False, force),
        "commanded": push_run(True, force),
        "measured": push_run(True, force, "measured"),
    }


def test_with_the_estimate_the_model_zmp_tracks_the_measured_zmp_closer(backward_push) -> None:
    rms = {k: zmp_rms_over_the_push(log) for k, log in backward_push.items()}
    first = {k: first_active(log) for k, log in backward_push.items()}
    tilt = {k: math.degrees(log.max_tilt()) for k, log in backward_push.items()}
    for k in rms:
        print(
            f"6 N backward push, estimate {k}: ZMP model-vs-contact RMS over the push "
            f"{rms[k] * 1e3:.4f} mm, first active {first[k]:.3f} s, max tilt {tilt[k]:.3f} deg, "
            f"fallen {backward_push[k].ever_fallen()}"
        )
    assert rms["commanded"] < 0.7 * rms["off"]
    assert first["commanded"] < first["off"]
    assert not backward_push["commanded"].ever_fallen()
    # The literal "measured q̈" prediction is the external wrench itself: added to the map
    # it double counts the push (the model ZMP is centimetres off) -- kept as an option only.
    assert rms["measured"] > 100 * rms["off"]


@pytest.mark.parametrize("force", [(0.0, 6.0, 0.0), (4.0, 0.0, 0.0)], ids=["6N-side", "4N-fwd"])
def test_other_pushes_tracking_with_and_without_the_estimate(force) -> None:
    logs = {k: push_run(k == "on", force) for k in ("off", "on")}
    rms = {k: zmp_rms_over_the_push(log) for k, log in logs.items()}
    first = {k: first_active(log) for k, log in logs.items()}
    print(
        f"push {force}: RMS off {rms['off'] * 1e3:.4f} mm, on {rms['on'] * 1e3:.4f} mm; first "
        f"active off {first['off']:.3f} s, on {first['on']:.3f} s; max tilt off "
        f"{math.degrees(logs['off'].max_tilt()):.3f}, on {math.degrees(logs['on'].max_tilt()):.3f}"
        " deg"
    )
    assert rms["on"] < rms["off"]
    assert first["on"] <= first["off"]
    assert not logs["on"].ever_fallen()


def test_measured_reference_recovers_the_push_wrench() -> None:
    """PyBullet: q̈_{k-1} = (v_k - v_{k-1}) / dt exactly, so with the measured q̈ the estimate
    is the push moved to the sole, -(F, r × F) (mode id: the estimate does not act)."""
    force = np.array([-3.0, 0.0, 0.0])
    ctrl = ApcController(
        ControllerConfig(mode="id", use_disturbance_estimate=True, estimate_reference="measured")
    )
    check = PUSH_START + 0.06  # 1 - exp(-2π 20 Hz 0.06 s) > 0.999 of the step
    with Simulator(SimConfig()) as sim:
        obs = sim.reset()
        sim.add_push(Push("trunk", tuple(force), (0.0, 0.0, 0.0), PUSH_START, PUSH_DURATION))
        while obs.time < check - 1e-9:
            cmd = ctrl.step(RobotState(obs.time, obs.q, obs.v, obs.foot_wrench))
            obs = sim.step(cmd.tau)
        cmd = ctrl.step(RobotState(obs.time, obs.q, obs.v, obs.foot_wrench))
        r = sim.link_pose("trunk")[0] - sim.link_pose("foot")[0]
        tilt = obs.foot_tilt
    expected = np.concatenate([-force, -np.cross(r, force)])
    print(f"estimate {np.round(cmd.disturbance_estimate, 4)}, push wrench {np.round(expected, 4)}")
    assert tilt < 1e-3
    np.testing.assert_allclose(cmd.disturbance_estimate, expected, atol=0.03 * np.abs(force).max())
