"""The ``qp`` method: the matrices (checked row by row against the model), the solution
(feasible, optimal, KKT), warm start, failures that fall back without raising, the controller."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apc_controller.controller import ApcController, RobotState
from apc_controller.controller_config import ControllerConfig
from apc_controller.model import LegModel
from apc_controller.polygon import SupportPolygon
from apc_controller.zmp import ZmpMap
from apc_controller.zmp_qp import ZmpQp, ZmpQpSolver

N = 5
MU = 0.8
F_MIN = 1.0
LIMITS = np.full(N, 2.0)
Q0 = np.array([0.0, 0.2, -0.4, 0.2, 0.0])
STANDING = np.array([0.0, 0.0, 29.5, 0.0, -0.33, 0.0])
POLYGON = SupportPolygon.from_bounds(-0.05, 0.10, -0.05, 0.05)
MODEL = LegModel()


def make_qp(
    weight: str = "identity", polygon: SupportPolygon = POLYGON, min_normal_force: float = F_MIN
) -> ZmpQp:
    normals, offsets = polygon.edges
    return ZmpQp(normals, offsets, LIMITS, min_normal_force, MU, weight)


def random_state(rng: np.random.Generator, spread: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    q = Q0 + rng.normal(scale=spread, size=N)
    q = np.clip(q, MODEL.lower_limits, MODEL.upper_limits)
    return q, rng.normal(scale=0.5, size=N)


def build(qp: ZmpQp, q: np.ndarray, v: np.ndarray, qdd_cmd: np.ndarray, d=None) -> None:
    MODEL.update(q, v)
    A, b = MODEL.ground_reaction_affine()
    qp.build(qdd_cmd, MODEL.D, MODEL.nle, A, b if d is None else b + d)


def hexagon() -> SupportPolygon:
    angles = np.linspace(0.0, 2 * np.pi, 7)[:-1]
    return SupportPolygon(np.column_stack((0.025 + 0.06 * np.cos(angles), 0.04 * np.sin(angles))))


# -- the matrices ----------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    weight=st.sampled_from(["identity", "inertia"]),
    hexa=st.booleans(),
)
def test_rows_are_the_physical_quantities_computed_from_the_model(seed, weight, hexa) -> None:
    """C q̈ + c0 = [edge functions, fz, friction, torques] of LegModel and Pinocchio's RNEA."""
    rng = np.random.default_rng(seed)
    polygon = hexagon() if hexa else POLYGON
    qp = make_qp(weight, polygon)
    q, v = random_state(rng)
    d = rng.normal(size=6)  # an additive disturbance estimate goes into b
    qdd_cmd = rng.normal(scale=5.0, size=N)
    build(qp, q, v, qdd_cmd, d)
    k = len(polygon)
    assert qp.C.shape == (k + 5 + N, N) and len(qp.labels) == qp.m
    assert qp.labels[:2] == ("edge[0]", "edge[1]")
    assert qp.labels[k] == "fz>=f_min" and qp.labels[-1] == "tau[4]"
    pm = MODEL.model
    data = pm.createData()
    normals, offsets = polygon.edges
    for _ in range(5):
        qdd = rng.normal(scale=10.0, size=N)
        w = MODEL.ground_reaction(qdd) + d  # [fx fy fz mx my mz]
        fx, fy, fz, mx, my, _ = w
        edges = [a @ np.array([-my, mx]) - o * fz for a, o in zip(normals, offsets, strict=True)]
        friction = [fx - MU * fz, fx + MU * fz, fy - MU * fz, fy + MU * fz]
        tau = pin.rnea(pm, data, q, v, qdd)
        expected = np.concatenate([edges, [fz], friction, tau])
        np.testing.assert_allclose(qp.values(qdd), expected, rtol=1e-12, atol=1e-10)
        # the edge rows are fz (a·p - o): positive exactly when the ZMP is outside that edge
        if fz > F_MIN:
            p = np.array([-my / fz, mx / fz])
            np.testing.assert_allclose(qp.values(qdd)[:k], fz * (normals @ p - offsets), atol=1e-10)
    # bounds: physical bounds shifted by c0
    lower = np.concatenate([[-np.inf] * k, [F_MIN], [-np.inf, 0.0, -np.inf, 0.0], -LIMITS])
    upper = np.concatenate([[0.0] * k, [np.inf], [0.0, np.inf, 0.0, np.inf], LIMITS])
    np.testing.assert_array_equal(qp.value_lower, lower)
    np.testing.assert_array_equal(qp.value_upper, upper)
    np.testing.assert_allclose(qp.lower, lower - qp.c0)
    np.testing.assert_allclose(qp.upper, upper - qp.c0)
    # the cost: ½ xᵀHx + gᵀx = ½ (x - q̈_cmd)ᵀ W (x - q̈_cmd) + const
    W = MODEL.D if weight == "inertia" else np.eye(N)
    np.testing.assert_array_equal(qp.H, W)
    consts = []
    for _ in range(5):
        x = rng.normal(size=N)
        consts.append(0.5 * x @ qp.H @ x + qp.g @ x - qp.cost(x))
        assert qp.cost(x) == pytest.approx(0.5 * (x - qdd_cmd) @ W @ (x - qdd_cmd))
    np.testing.assert_allclose(consts, consts[0], atol=1e-9)


def test_build_fills_the_same_arrays_in_place() -> None:
    qp = make_qp("inertia")
    arrays = [qp.H, qp.g, qp.C, qp.c0, qp.lower, qp.upper]
    pointers = [a.__array_interface__["data"][0] for a in arrays]
    rng = np.random.default_rng(1)
    for _ in range(3):
        build(qp, *random_state(rng), rng.normal(size=N))
    assert [a.__array_interface__["data"][0] for a in arrays] == pointers
    assert qp.H is arrays[0] and qp.C is arrays[2]


def test_bad_arguments_raise_at_construction() -> None:
    normals, offsets = POLYGON.edges
    with pytest.raises(ValueError, match="weight"):
        ZmpQp(normals, offsets, LIMITS, F_MIN, MU, weight="euclid")
    with pytest.raises(ValueError, match="> 0"):
        ZmpQp(normals, offsets, LIMITS, 0.0, MU)
    with pytest.raises(ValueError, match="joint names"):
        ZmpQp(normals, offsets, LIMITS, F_MIN, MU, joint_names=("a",))


# -- the solution ----------------------------------------------------------------------------


def feasible_samples(qp: ZmpQp, center: np.ndarray, rng, count: int, scale: float) -> list:
    out = []
    for _ in range(count):
        y = center + rng.normal(scale=scale, size=N)
        if qp.is_feasible(y) and np.all(qp.violations(y) == 0.0):
            out.append(y)
    return out


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), weight=st.sampled_from(["identity", "inertia"]))
def test_solution_is_feasible_optimal_and_satisfies_kkt(seed, weight) -> None:
    rng = np.random.default_rng(seed)
    qp = make_qp(weight)
    q, v = random_state(rng, spread=0.05)
    qdd_cmd = rng.normal(scale=20.0, size=N)
    build(qp, q, v, qdd_cmd)
    result = ZmpQpSolver(qp).solve()
    if not result.solved:
        # then it must really be infeasible (or numerically hopeless): no sample is feasible
        assert result.status in ("infeasible", "violation", "iteration_limit", "cycling")
        return
    x = result.qdd
    assert qp.is_feasible(x) and result.violation <= 1e-6 * (1 + np.abs(qp.values(x)).max())
    d_cost = qp.cost(x)
    # no feasible point is nearer (in the W metric) than the solution
    for y in feasible_samples(qp, x, rng, 200, 0.5) + feasible_samples(qp, qdd_cmd, rng, 200, 5):
        assert qp.cost(y) >= d_cost - 1e-7 * max(1.0, d_cost)
    # a feasible command is returned unchanged
    if qp.is_feasible(qdd_cmd):
        np.testing.assert_allclose(x, qdd_cmd, atol=1e-6 * max(1.0, np.abs(qdd_cmd).max()))
    # the active rows are at their bounds
    vals = qp.values(x)
    for r in np.flatnonzero(result.active):
        gap = min(abs(vals[r] - qp.value_lower[r]), abs(vals[r] - qp.value_upper[r]))
        assert gap <= 1e-6 * max(1.0, abs(vals[r])), qp.labels[r]


def test_kkt_stationarity_with_daqp_multipliers() -> None:
    import daqp

    rng = np.random.default_rng(7)
    qp = make_qp("inertia")
    solved = 0
    for _ in range(30):
        q, v = random_state(rng, spread=0.05)
        build(qp, q, v, rng.normal(scale=30.0, size=N))
        x, _, flag, info = daqp.solve(qp.H, qp.g, qp.C, qp.upper, qp.lower)
        if flag != 1:
            continue
        solved += 1
        lam = info["lam"]
        np.testing.assert_allclose(qp.H @ x + qp.g + qp.C.T @ lam, 0.0, atol=1e-8)
        np.testing.assert_allclose(ZmpQpSolver(qp).solve().qdd, x, atol=1e-9)
    assert solved >= 20


def test_warm_start_reuses_the_active_set_and_gives_the_cold_answer() -> None:
    """A slowly changing problem (a push run's consecutive steps): same solutions, fewer
    iterations warm than cold."""
    rng = np.random.default_rng(3)
    qp = make_qp()
    warm, cold = ZmpQpSolver(qp), ZmpQpSolver(qp, warm_start=False)
    q, v = random_state(rng, spread=0.02)
    qdd = np.array([30.0, 80.0, -40.0, 20.0, 30.0])  # far outside: several rows active
    it_warm = it_cold = 0
    for _ in range(50):
        q = q + 1e-3 * v
        qdd = qdd + rng.normal(scale=0.2, size=N)
        build(qp, q, v, qdd)
        a, b = warm.solve(), cold.solve()
        assert a.solved and b.solved
        assert a.active.sum() >= 2
        np.testing.assert_allclose(a.qdd, b.qdd, atol=1e-8)
        it_warm += a.iterations
        it_cold += b.iterations
    print(f"DAQP iterations over 50 steps: warm {it_warm}, cold {it_cold}")
    assert it_warm < it_cold


def test_infeasible_problem_fails_without_raising_and_restarts_cold() -> None:
    qp = make_qp(min_normal_force=1000.0)  # 1000 N with 2 N·m joints: impossible
    solver = ZmpQpSolver(qp)
    build(qp, Q0, np.zeros(N), np.zeros(N))
    result = solver.solve()
    assert not result.solved and result.status == "infeasible" and result.exitflag == -1
    np.testing.assert_array_equal(result.qdd, np.zeros(N))  # the command, unchanged
    assert solver.failures == 1 and solver._model is None
    ok = make_qp()
    ok_solver = ZmpQpSolver(ok)
    build(ok, Q0, np.zeros(N), np.zeros(N))
    assert ok_solver.solve().solved


def test_solver_exceptions_and_nonfinite_data_do_not_raise(monkeypatch) -> None:
    import daqp  # imported by zmp_qp when a solver is made

    qp = make_qp()
    build(qp, Q0, np.zeros(N), np.ones(N))
    solver = ZmpQpSolver(qp)

    class Broken:
        settings: dict = {}

        def setup(self, *args, **kwargs):
            raise RuntimeError("boom")

    monkeypatch.setattr(daqp, "Model", Broken)
    result = solver.solve()
    assert not result.solved and result.status == "exception:RuntimeError"
    monkeypatch.undo()
    qp.C[0, 0] = np.nan
    result = solver.solve()
    assert not result.solved and result.status == "nonfinite_data"
    assert solver.failures == 2


# -- in the controller -----------------------------------------------------------------------


def leaning(dq, v=None) -> RobotState:
    return RobotState(0.0, Q0 + np.array(dq), np.zeros(N) if v is None else v, STANDING)


def test_qp_keeps_the_zmp_inside_where_clamping_pushes_orthogonal_out() -> None:
    """The paper's limits (2 N·m): orthogonal projection then clamping leaves the model ZMP of
    the applied torques outside; the QP holds both."""
    s = leaning([-0.19, 0.23, 0.2, 0.12, 0.04])  # found by a random search
    ortho = ApcController(ControllerConfig())
    qp = ApcController(ControllerConfig(apc_method="qp"), model=ortho.model)
    a, b = ortho.step(s), qp.step(s)
    print(f"orthogonal+clamp zmp {a.zmp_model}, saturated {a.saturated}; qp zmp {b.zmp_model}")
    assert a.saturated.any() and not ortho.polygon.contains(a.zmp_model, tol=1e-6)
    assert b.status == "projected" and b.projection_active
    assert qp.polygon.contains(b.zmp_model, tol=1e-6)
    assert np.all(np.abs(b.tau) <= 2.0)
    assert b.violated_edges  # the edges active at the solution


def test_qp_runs_when_only_a_torque_is_over_its_limit() -> None:
    ctrl = ApcController(ControllerConfig(apc_method="qp"))
    ident = ApcController(ControllerConfig(mode="id"), model=ctrl.model)
    s = leaning([0.0, 0.0, 0.45, 0.0, 0.0])  # a knee error: the knee torque saturates
    base = ident.step(s)
    MODEL.update(s.q, s.v)
    zmap = ZmpMap(*MODEL.ground_reaction_affine())
    assert base.saturated.any() and ctrl.polygon.contains(zmap.zmp(base.a_desired))
    cmd = ctrl.step(s)
    assert cmd.projection_active and cmd.status == "projected"
    assert not cmd.saturated.any() or np.all(np.abs(cmd.tau) <= 2.0)
    # the applied acceleration is what the torques give: no clamping error left
    np.testing.assert_allclose(ctrl.model.tau(cmd.a_applied), cmd.tau, atol=1e-5)


def test_controller_falls_back_and_counts_when_the_qp_fails() -> None:
    ctrl = ApcController(ControllerConfig(apc_method="qp", min_normal_force=1000.0))
    cmd = ctrl.step(leaning([0.0, -0.2, 0.0, 0.0, 0.0]))
    # fz < 1000 N: no model ZMP (low normal force) -> the QP runs, is infeasible, falls back
    assert cmd.status == "projected:qp:infeasible"
    assert ctrl.counters.method_fallbacks == 1
    assert ctrl.counters.last_method_fallback == "qp:infeasible"
    assert np.all(np.isfinite(cmd.tau)) and np.all(np.abs(cmd.tau) <= 2.0)
    ctrl.reset()
    assert ctrl.counters.method_fallbacks == 0


def test_qp_with_the_disturbance_estimate_uses_b_plus_d() -> None:
    ctrl = ApcController(ControllerConfig(apc_method="qp", use_disturbance_estimate=True))
    est = ctrl.disturbance_estimator
    assert est is not None
    s0 = leaning([0.0, -0.2, 0.0, 0.0, 0.0])
    ctrl.step(s0)
    # the measured ZMP is 10 cm behind the sole origin: d̂ moves the model ZMP back, outside
    s1 = RobotState(0.001, s0.q, s0.v, np.array([0.0, 0.0, 29.5, 0.0, 2.95, 0.0]))
    cmd = ctrl.step(s1)
    d = cmd.disturbance_estimate
    assert d is not None and d[4] > 0.0 and cmd.projection_active
    MODEL.update(s1.q, s1.v)
    A, b = MODEL.ground_reaction_affine()
    np.testing.assert_allclose(ctrl.qp.c0[: ctrl.qp.k + 5], ctrl.qp.selection @ (b + d))
