"""Projection onto ZMP-planes (Eq. 18-21): property tests and the degenerate cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from plane_checks import null_space, random_leg_case, well_conditioned

from apc_controller.projection import METHODS, project, project_onto_planes

N = 5
finite = st.floats(-100.0, 100.0, allow_nan=False, allow_infinity=False)
vectors = arrays(np.float64, N, elements=finite)


@settings(max_examples=300, deadline=None)
@given(
    qdd=vectors,
    W=arrays(np.float64, (2, N), elements=finite),
    w0=arrays(np.float64, 2, elements=finite),
    k=st.sampled_from([1, 2]),
)
def test_projection_is_on_the_planes_and_nearest(qdd, W, w0, k) -> None:
    W, w0 = W[:k], w0[:k]
    if not well_conditioned(W):
        return
    res = project_onto_planes(qdd, W, w0)
    assert res.rank == k and not res.degenerate
    scale = max(1.0, np.abs(W).max() * np.abs(res.qdd).max(), np.abs(w0).max())
    assert np.all(np.abs(W @ res.qdd + w0) <= 1e-9 * scale)
    assert res.residual <= 1e-9 * scale
    # closed form of Eq. 21
    closed = qdd - W.T @ np.linalg.solve(W @ W.T, W @ qdd + w0)
    np.testing.assert_allclose(res.qdd, closed, atol=1e-8 * max(1.0, np.abs(closed).max()))
    # nearest: no random point of the plane(s) is closer
    Z = null_space(W)
    d = np.linalg.norm(res.qdd - qdd)
    rng = np.random.default_rng(0)
    for _ in range(20):
        other = res.qdd + Z @ rng.normal(scale=10.0, size=Z.shape[1])
        assert np.linalg.norm(other - qdd) >= d - 1e-9 * max(1.0, d)


@settings(max_examples=100, deadline=None)
@given(qdd=vectors, W=arrays(np.float64, (2, N), elements=finite), k=st.sampled_from([1, 2]))
def test_a_point_already_on_the_planes_is_unchanged(qdd, W, k) -> None:
    W = W[:k]
    if not well_conditioned(W):
        return
    w0 = -W @ qdd
    res = project_onto_planes(qdd, W, w0)
    np.testing.assert_allclose(res.qdd, qdd, atol=1e-9 * max(1.0, np.abs(qdd).max()))


@settings(max_examples=100, deadline=None)
@given(
    qdd=vectors,
    W=arrays(np.float64, (2, N), elements=finite),
    w0=arrays(np.float64, 2, elements=finite),
    diag=arrays(np.float64, N, elements=st.floats(0.1, 10.0)),
)
def test_metric_projection_satisfies_kkt(qdd, W, w0, diag) -> None:
    if not well_conditioned(W):
        return
    rng = np.random.default_rng(1)
    Q, _ = np.linalg.qr(rng.normal(size=(N, N)))
    M = Q @ np.diag(diag) @ Q.T
    res = project_onto_planes(qdd, W, w0, metric=M)
    assert res.rank == 2
    scale = max(1.0, np.abs(W).max() * np.abs(res.qdd).max(), np.abs(w0).max())
    assert np.all(np.abs(W @ res.qdd + w0) <= 1e-9 * scale)
    # stationarity: M (x - qdd) lies in the row space of W
    g = M @ (res.qdd - qdd)
    lam, *_ = np.linalg.lstsq(W.T, g, rcond=None)
    np.testing.assert_allclose(W.T @ lam, g, atol=1e-8 * max(1.0, np.abs(g).max()))


def test_parallel_and_vanishing_planes_give_no_nan() -> None:
    qdd = np.array([1.0, -2.0, 3.0, 0.5, 0.0])
    w = np.array([1.0, 2.0, 0.0, -1.0, 0.5])
    # distinct parallel planes: cannot both hold; the first is met, the rest reported
    res = project_onto_planes(qdd, np.vstack([w, 2 * w]), np.array([1.0, 5.0]))
    assert np.all(np.isfinite(res.qdd)) and res.rank == 1 and res.degenerate
    assert w @ res.qdd + 1.0 == pytest.approx(0.0, abs=1e-12)
    assert res.residual == pytest.approx(3.0)
    # the same plane twice: consistent, one row used
    res = project_onto_planes(qdd, np.vstack([w, -3 * w]), np.array([1.0, -3.0]))
    assert res.rank == 1 and res.residual < 1e-12
    # nearly parallel
    res = project_onto_planes(qdd, np.vstack([w, w + 1e-14]), np.array([1.0, 1.0]))
    assert np.all(np.isfinite(res.qdd)) and res.rank == 1
    # vanishing normal: unchanged, flagged
    res = project_onto_planes(qdd, np.zeros((1, 5)), np.array([1.0]))
    np.testing.assert_array_equal(res.qdd, qdd)
    assert res.rank == 0 and res.degenerate and res.residual == 1.0
    res = project_onto_planes(qdd, np.full((1, 5), 1e-300), np.array([1.0]))
    assert np.all(np.isfinite(res.qdd)) and res.degenerate
    # non-finite input
    res = project_onto_planes(qdd, np.full((1, 5), np.nan), np.array([1.0]))
    np.testing.assert_array_equal(res.qdd, qdd)
    assert res.degenerate and res.residual == np.inf
    # metric that is not positive definite
    res = project_onto_planes(qdd, w[None], np.array([1.0]), metric=-np.eye(5))
    assert res.degenerate


def test_dispatcher_knows_the_papers_method() -> None:
    assert "orthogonal" in METHODS
    w = np.array([[1.0, 0, 0, 0, 0]])
    res = project("orthogonal", np.ones(5), w, np.array([0.0]))
    np.testing.assert_allclose(res.qdd, [0, 1, 1, 1, 1])


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_projected_acceleration_puts_the_zmp_on_the_violated_edge(seed) -> None:
    _, polygon, zmap, qdd, zmp = random_leg_case(seed)
    normals, offsets = polygon.edges
    if zmp is None or polygon.contains(zmp):
        return
    edges = polygon.nearest_violated_edges(zmp)
    planes = [zmap.edge_plane(normals[i], offsets[i]) for i in edges]
    W = np.array([p[0] for p in planes])
    w0 = np.array([p[1] for p in planes])
    res = project_onto_planes(qdd, W, w0)
    new = zmap.zmp(res.qdd)
    if new is None:  # the projection may take the normal force below the minimum
        return
    for i in edges:
        assert normals[i] @ new == pytest.approx(offsets[i], abs=1e-9)
    if len(edges) == 2:
        np.testing.assert_allclose(new, polygon.closest_point(zmp), atol=1e-9)
