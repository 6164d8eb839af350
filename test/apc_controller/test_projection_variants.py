"""Projection variants (scaled, inertia_weighted, qp planes) and the apc.method switch."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from plane_checks import null_space, random_leg_case, well_conditioned

from apc_controller.controller import ApcController, RobotState
from apc_controller.controller_config import ControllerConfig
from apc_controller.controller_params import config_from_params, config_to_params
from apc_controller.projection import (
    METHODS,
    SCALE_RANGE,
    project,
    project_inertia_weighted,
    project_onto_planes,
    project_qp_planes,
    project_scaled,
)
from apc_controller.zmp import ZmpMap

N = 5
# No subnormals: a plane coefficient of 5e-324 makes W @ x underflow to 0 for any x of a unit
# scale, so "a larger scale violates the plane" has no floating-point meaning there.
finite = st.floats(-100.0, 100.0, allow_nan=False, allow_infinity=False, allow_subnormal=False)
vectors = arrays(np.float64, N, elements=finite)
Q0 = np.array([0.0, 0.2, -0.4, 0.2, 0.0])
STANDING = np.array([0.0, 0.0, 29.5, 0.0, -0.33, 0.0])


def spd(seed: int, low: float = 0.01, high: float = 1.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(N, N)))
    return Q @ np.diag(rng.uniform(low, high, N)) @ Q.T


def plane_scale(W: np.ndarray, x: np.ndarray, w0: np.ndarray) -> float:
    return max(1.0, np.abs(W).max() * np.abs(x).max(), np.abs(w0).max())


# -- scaled ----------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(
    qdd=vectors,
    W=arrays(np.float64, (4, N), elements=finite),
    w0=arrays(np.float64, 4, elements=finite),
    k=st.integers(1, 4),
)
def test_scaled_is_parallel_feasible_on_the_binding_plane_and_the_largest_scale(
    qdd, W, w0, k
) -> None:
    W, w0 = W[:k], w0[:k]
    res = project_scaled(qdd, W, w0)
    if res.fallback:
        # Fallback only when no scale in [0, 1] satisfies every row.
        assert res.fallback == "scaled:no_scale_in_range"
        for s in np.linspace(0.0, 1.0, 101):
            x = s * qdd
            assert np.any(W @ x + w0 > -1e-12 * plane_scale(W, x, w0))
        return
    s = res.scale
    assert SCALE_RANGE[0] <= s <= SCALE_RANGE[1]
    np.testing.assert_array_equal(res.qdd, s * qdd)  # parallel to the input, same direction
    tol = 1e-9 * plane_scale(W, qdd, w0)
    values = W @ res.qdd + w0
    assert np.all(values <= tol) and res.residual <= tol
    if s < 1.0:  # a plane binds: the tip is on it, and any larger scale violates a row
        assert res.rank == 1
        assert np.min(np.abs(values)) <= tol
        bigger = min(1.0, s + 1e-6 * max(1.0, s))
        assert np.any(W @ (bigger * qdd) + w0 > 0.0)
    else:
        assert res.rank == 0  # already inside: unchanged


def test_scaled_rule_for_one_and_two_violated_planes() -> None:
    qdd = np.array([1.0, 2.0, 0.0, 0.0, 0.0])
    w1 = np.array([1.0, 0.0, 0.0, 0.0, 0.0])
    w2 = np.array([0.0, 1.0, 0.0, 0.0, 0.0])
    # one plane: s = -w0 / (w·q̈) = 0.5 / 1
    res = project_scaled(qdd, w1[None], np.array([-0.5]))
    assert res.scale == pytest.approx(0.5) and not res.fallback
    assert w1 @ res.qdd - 0.5 == pytest.approx(0.0, abs=1e-15)
    # two planes: s = min(0.5 / 1, 1.5 / 2) = 0.5 -> on plane 1, inside plane 2
    res = project_scaled(qdd, np.vstack([w1, w2]), np.array([-0.5, -1.5]))
    assert res.scale == pytest.approx(0.5)
    assert w1 @ res.qdd == pytest.approx(0.5) and w2 @ res.qdd < 1.5
    # the other order of the scales
    res = project_scaled(qdd, np.vstack([w1, w2]), np.array([-0.9, -0.4]))
    assert res.scale == pytest.approx(0.2)
    assert w2 @ res.qdd == pytest.approx(0.4) and w1 @ res.qdd < 0.9


def test_scaled_degenerate_cases_fall_back_to_orthogonal() -> None:
    qdd = np.array([1.0, 2.0, 0.0, 0.0, 0.0])
    w = np.array([1.0, 0.0, 0.0, 0.0, 0.0])
    # even q̈ = 0 is outside (w0 > 0): no scale helps
    res = project_scaled(qdd, w[None], np.array([0.5]))
    assert res.fallback == "scaled:no_scale_in_range" and np.isnan(res.scale)
    np.testing.assert_allclose(res.qdd, project_onto_planes(qdd, w[None], np.array([0.5])).qdd)
    # the plane is parallel to the command (w·q̈ = 0) and violated
    w_perp = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    res = project_scaled(qdd, w_perp[None], np.array([0.3]))
    assert res.fallback == "scaled:no_scale_in_range"
    assert w_perp @ res.qdd + 0.3 == pytest.approx(0.0, abs=1e-15)
    # explicit fallback planes are the ones used
    other = (np.array([[0.0, 1.0, 0.0, 0.0, 0.0]]), np.array([-1.0]))
    res = project_scaled(qdd, w[None], np.array([0.5]), fallback=other)
    np.testing.assert_allclose(res.qdd, [1.0, 1.0, 0.0, 0.0, 0.0])
    # non-finite input: flagged, finite output where possible
    res = project_scaled(np.array([np.nan, 0, 0, 0, 0]), w[None], np.array([0.5]))
    assert res.fallback == "scaled:nonfinite"


# -- inertia_weighted ------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(
    qdd=vectors,
    W=arrays(np.float64, (2, N), elements=finite),
    w0=arrays(np.float64, 2, elements=finite),
    k=st.sampled_from([1, 2]),
    seed=st.integers(0, 2**32 - 1),
)
def test_inertia_weighted_is_on_the_planes_and_the_minimiser_in_the_d_metric(
    qdd, W, w0, k, seed
) -> None:
    W, w0 = W[:k], w0[:k]
    if not well_conditioned(W):
        return
    D = spd(seed)
    res = project_inertia_weighted(qdd, W, w0, D)
    assert res.rank == k and not res.degenerate
    scale = plane_scale(W, res.qdd, w0)
    assert np.all(np.abs(W @ res.qdd + w0) <= 1e-9 * scale)
    # same as the general Gram-Schmidt path and the closed form with an explicit solve
    general = project_onto_planes(qdd, W, w0, metric=D)
    DinvWt = np.linalg.solve(D, W.T)
    closed = qdd - DinvWt @ np.linalg.solve(W @ DinvWt, W @ qdd + w0)
    for other in (general.qdd, closed):
        np.testing.assert_allclose(res.qdd, other, atol=1e-7 * max(1.0, np.abs(closed).max()))
    # minimiser: no point of the plane(s) is nearer in the D metric
    e = res.qdd - qdd
    d_best = float(e @ D @ e)
    Z = null_space(W)
    rng = np.random.default_rng(seed)
    for _ in range(20):
        other = res.qdd + Z @ rng.normal(scale=10.0, size=Z.shape[1])
        f = other - qdd
        assert float(f @ D @ f) >= d_best - 1e-9 * max(1.0, d_best)
    # the torque change D Δq̈ is a combination of the plane normals (Gauss: Δτ = -Wᵀλ)
    dtau = D @ e
    lam, *_ = np.linalg.lstsq(W.T, dtau, rcond=None)
    np.testing.assert_allclose(W.T @ lam, dtau, atol=1e-7 * max(1.0, np.abs(dtau).max()))


def test_inertia_weighted_with_identity_is_the_orthogonal_projection() -> None:
    rng = np.random.default_rng(2)
    for _ in range(20):
        qdd, W, w0 = rng.normal(size=N), rng.normal(size=(2, N)), rng.normal(size=2)
        np.testing.assert_allclose(
            project_inertia_weighted(qdd, W, w0, np.eye(N)).qdd,
            project_onto_planes(qdd, W, w0).qdd,
            atol=1e-12,
        )


def test_inertia_weighted_degenerate_inputs_give_no_nan() -> None:
    qdd = np.array([1.0, -2.0, 3.0, 0.5, 0.0])
    w = np.array([1.0, 2.0, 0.0, -1.0, 0.5])
    D = spd(5)
    res = project_inertia_weighted(qdd, np.vstack([w, 2 * w]), np.array([1.0, 5.0]), D)
    assert np.all(np.isfinite(res.qdd)) and res.rank == 1 and res.degenerate
    res = project_inertia_weighted(qdd, w[None], np.array([1.0]), -np.eye(N))
    assert res.degenerate and np.array_equal(res.qdd, qdd)
    res = project_inertia_weighted(qdd, np.zeros((1, N)), np.array([1.0]), D)
    assert res.rank == 0 and res.degenerate


# -- qp on the planes only ---------------------------------------------------------------------


@settings(max_examples=100, deadline=None)
@given(
    qdd=vectors,
    W=arrays(np.float64, (4, N), elements=finite),
    w0=arrays(np.float64, 4, elements=st.floats(-100.0, -0.01)),
)
def test_qp_planes_solution_is_feasible_and_nearest(qdd, W, w0) -> None:
    # w0 < 0: x = 0 is strictly feasible, so the QP is feasible
    res = project_qp_planes(qdd, W, w0)
    assert not res.fallback
    x = res.qdd
    assert np.all(W @ x + w0 <= 1e-6 * plane_scale(W, x, w0))
    d = np.linalg.norm(x - qdd)
    rng = np.random.default_rng(0)
    for _ in range(50):  # random feasible points: on segments from 0 (feasible) outwards
        y = rng.normal(scale=5.0, size=N)
        if np.all(W @ y + w0 <= 0.0):
            assert np.linalg.norm(y - qdd) >= d - 1e-6 * max(1.0, d)
    if np.all(W @ qdd + w0 <= 0.0):
        np.testing.assert_allclose(x, qdd, atol=1e-6 * max(1.0, np.abs(qdd).max()))


def test_qp_planes_failure_falls_back_without_raising() -> None:
    qdd = np.ones(N)
    w = np.array([[1.0, 0, 0, 0, 0], [-1.0, 0, 0, 0, 0]])
    res = project_qp_planes(qdd, w, np.array([1.0, 1.0]))  # x0 <= -1 and x0 >= 1
    assert res.fallback.startswith("qp:")
    assert np.all(np.isfinite(res.qdd))


# -- the registry and the controller ---------------------------------------------------------


def test_every_method_is_registered_and_accepted_by_the_config() -> None:
    assert set(METHODS) == {"orthogonal", "scaled", "inertia_weighted", "qp"}
    for method in METHODS:
        config = ControllerConfig(apc_method=method)
        assert config_from_params(config_to_params(config)) == config
    w = np.array([[1.0, 0, 0, 0, 0]])
    for method in ("orthogonal", "scaled", "inertia_weighted", "qp"):
        res = project(method, np.ones(5), w, np.array([-0.5]), D=np.eye(5))
        assert res.qdd[0] == pytest.approx(0.5, abs=1e-6), method


def leaning_state(dq: np.ndarray) -> RobotState:
    return RobotState(0.0, Q0 + dq, np.zeros(5), STANDING)


@pytest.mark.parametrize("method", ["orthogonal", "scaled", "inertia_weighted", "qp"])
@pytest.mark.parametrize(
    ("dq", "edges"),
    [
        ([0.0, -0.2, 0.0, 0.0, 0.0], {3}),  # leaning back: behind the heel (x_min)
        ([0.2, -0.2, 0.0, 0.0, 0.0], {0, 3}),  # the corner (y_min, x_min)
    ],
    ids=["edge", "corner"],
)
def test_each_method_puts_the_model_zmp_inside_the_polygon(method, dq, edges) -> None:
    """Large limits: the torques are applied as computed, the model ZMP is exact."""
    config = ControllerConfig(apc_method=method, effort_limits=100.0)
    ctrl = ApcController(config)
    ident = ApcController(ControllerConfig(mode="id", effort_limits=100.0), model=ctrl.model)
    s = leaning_state(np.array(dq))
    base = ident.step(s)
    assert not ctrl.polygon.contains(base.zmp_model)
    cmd = ctrl.step(s)
    assert cmd.projection_active and cmd.status == "projected", cmd.status
    assert set(cmd.violated_edges) <= edges and cmd.violated_edges
    assert ctrl.polygon.contains(cmd.zmp_model, tol=1e-9)
    normals, offsets = ctrl.polygon.edges
    # on (at least) one violated edge
    dist = [normals[i] @ cmd.zmp_model - offsets[i] for i in edges]
    assert min(abs(d) for d in dist) < 1e-8
    model = ctrl.model
    model.update(s.q, s.v)
    delta = cmd.a_applied - cmd.a_desired
    if method == "scaled":
        scale = (cmd.a_applied @ cmd.a_desired) / (cmd.a_desired @ cmd.a_desired)
        assert 0.0 <= scale <= 1.0
        np.testing.assert_allclose(cmd.a_applied, scale * cmd.a_desired, atol=1e-12)
    if method == "inertia_weighted":
        # D Δq̈ in the span of the violated planes' normals
        zmap = ZmpMap(*model.ground_reaction_affine())
        W = np.array([zmap.edge_plane(normals[i], offsets[i])[0] for i in cmd.violated_edges])
        dtau = model.D @ delta
        lam, *_ = np.linalg.lstsq(W.T, dtau, rcond=None)
        np.testing.assert_allclose(W.T @ lam, dtau, atol=1e-9)
    if method in ("orthogonal", "qp") and len(edges) == 1:
        # one edge, no other constraint active: the QP is the orthogonal projection
        ortho = ApcController(ControllerConfig(effort_limits=100.0), model=model).step(s)
        np.testing.assert_allclose(cmd.a_applied, ortho.a_applied, atol=1e-6)


@pytest.mark.parametrize("method", ["scaled", "inertia_weighted", "qp"])
def test_inactive_steps_are_bit_identical_to_inverse_dynamics(method) -> None:
    ctrl = ApcController(ControllerConfig(apc_method=method))
    ident = ApcController(ControllerConfig(mode="id"), model=ctrl.model)
    rng = np.random.default_rng(0)
    traj = ctrl.trajectory
    for t in rng.uniform(0.0, 10.0, 200):
        q_r, v_r, _ = traj.sample(t)
        s = RobotState(t, q_r + rng.normal(scale=2e-3, size=5), v_r, STANDING)
        a, b = ctrl.step(s), ident.step(s)
        assert not a.projection_active and a.status == "ok"
        assert a.tau.tobytes() == b.tau.tobytes()
        assert a.zmp_model.tobytes() == b.zmp_model.tobytes()


def test_scaled_fallback_is_reported_and_counted(monkeypatch) -> None:
    import apc_controller.controller as controller_module

    ctrl = ApcController(ControllerConfig(apc_method="scaled", effort_limits=100.0))
    real = controller_module.project_scaled

    def no_scale(qdd, W, w0, fallback=None):
        return real(qdd, W, np.abs(w0) + 1.0, fallback)  # q̈ = 0 outside every edge

    monkeypatch.setattr(controller_module, "project_scaled", no_scale)
    cmd = ctrl.step(leaning_state(np.array([0.0, -0.2, 0.0, 0.0, 0.0])))
    assert cmd.status == "projected:scaled:no_scale_in_range"
    assert ctrl.counters.method_fallbacks == 1
    assert ctrl.counters.last_method_fallback == "scaled:no_scale_in_range"
    assert cmd.zmp_model[0] == pytest.approx(-0.05, abs=1e-9)  # orthogonal onto x_min


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_methods_on_random_states_of_the_leg(seed) -> None:
    """Random (q, q̇, q̈): every plane method ends on the violated edge(s) or inside."""
    model, polygon, zmap, qdd, zmp = random_leg_case(seed)
    normals, offsets = polygon.edges
    if zmp is None or polygon.contains(zmp) or zmap.zmp(np.zeros(5)) is None:
        return
    edges = polygon.nearest_violated_edges(zmp)
    W = np.array([zmap.edge_plane(normals[i], offsets[i])[0] for i in edges])
    w0 = np.array([zmap.edge_plane(normals[i], offsets[i])[1] for i in edges])
    planes = [zmap.edge_plane(normals[i], offsets[i]) for i in range(len(polygon))]
    W_all = np.array([p[0] for p in planes])
    w0_all = np.array([p[1] for p in planes])
    res = project_inertia_weighted(qdd, W, w0, model.D)
    assert np.all(np.abs(W @ res.qdd + w0) <= 1e-9 * plane_scale(W, res.qdd, w0))
    res = project_scaled(qdd, W_all, w0_all, fallback=(W, w0))
    if not res.fallback:
        new = zmap.zmp(res.qdd)
        assert new is not None and polygon.contains(new, tol=1e-9)
        # the zero-acceleration ZMP is inside here, so the scaled one stops on the boundary
        if polygon.contains(zmap.zmp(np.zeros(5))):
            assert np.min(np.abs(polygon.signed_distances(new))) < 1e-9


# -- cost of a step ---------------------------------------------------------------------------


def test_step_cost_per_method() -> None:
    """p50/p99 of ``step`` on the states of a closed loop with a corner push (9 N, 3 N), every
    step and the active ones. Printed for the record; the bound only catches a 10x accident
    (the machine is shared: p99 is noisy)."""
    import time

    from sim_bridge.push import Push
    from sim_bridge.simulator import SimConfig, Simulator

    recorder = ApcController(ControllerConfig())
    states = []
    with Simulator(SimConfig()) as sim:
        obs = sim.reset()
        sim.add_push(Push("trunk", (9.0, 3.0, 0.0), (0.0, 0.0, 0.0), 0.3, 0.125))
        for _ in range(1000):
            s = RobotState(obs.time, obs.q, obs.v, obs.foot_wrench)
            states.append(s)
            obs = sim.step(recorder.step(s).tau)
    variants = [("id", "orthogonal", False)] + [("apc", m, False) for m in METHODS]
    variants += [("apc", "orthogonal", True), ("apc", "qp", True)]
    for mode, method, estimate in variants:
        ctrl = ApcController(
            ControllerConfig(mode=mode, apc_method=method, use_disturbance_estimate=estimate)
        )
        times, active = [], []
        for _ in range(3):
            ctrl.reset()
            for s in states:
                t0 = time.perf_counter()
                cmd = ctrl.step(s)
                times.append(time.perf_counter() - t0)
                active.append(cmd.projection_active)
        us = np.array(times[len(states) :]) * 1e6  # first pass: warm-up
        act = np.array(active[len(states) :])
        p50, p99 = np.percentile(us, [50, 99])
        a50, a99 = np.percentile(us[act], [50, 99]) if act.any() else (0.0, 0.0)
        print(
            f"{mode}/{method}{' +estimate' if estimate else ''}: all p50 {p50:.1f} us p99 "
            f"{p99:.1f} us; active ({act.sum() // 2} steps) p50 {a50:.1f} us p99 {a99:.1f} us"
        )
        assert p50 < 1000.0
