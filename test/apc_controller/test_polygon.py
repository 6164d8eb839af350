"""SupportPolygon: construction checks, margin, containment, nearest violated edges."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apc_controller.polygon import SupportPolygon
from msg_tools.errors import ConfigError

PAPER = SupportPolygon.from_bounds(-0.05, 0.10, -0.05, 0.05)
HEXAGON = SupportPolygon(
    [(0.1, 0.0), (0.05, 0.08), (-0.05, 0.08), (-0.1, 0.0), (-0.05, -0.08), (0.05, -0.08)]
)


def test_rectangle_edges() -> None:
    np.testing.assert_allclose(
        PAPER.vertices, [(-0.05, -0.05), (0.1, -0.05), (0.1, 0.05), (-0.05, 0.05)]
    )
    normals, offsets = PAPER.edges
    np.testing.assert_allclose(normals, [(0, -1), (1, 0), (0, 1), (-1, 0)], atol=1e-15)
    np.testing.assert_allclose(offsets, [0.05, 0.10, 0.05, 0.05])
    assert PAPER.area() == pytest.approx(0.015)
    assert SupportPolygon.from_flat(PAPER.to_flat()) == PAPER


def test_contains() -> None:
    assert PAPER.contains((0.0, 0.0))
    assert PAPER.contains((0.10, 0.05))  # boundary counts as inside
    assert not PAPER.contains((0.1001, 0.0))
    assert not PAPER.contains((0.0, -0.0501))
    assert not PAPER.contains((np.nan, 0.0))
    assert PAPER.contains((0.1001, 0.0), tol=1e-3)


def test_nearest_violated_edges_rectangle() -> None:
    # edges: 0 = y_min, 1 = x_max, 2 = y_max, 3 = x_min
    assert PAPER.nearest_violated_edges((0.0, 0.0)) == ()
    assert PAPER.nearest_violated_edges((0.2, 0.0)) == (1,)
    assert PAPER.nearest_violated_edges((-0.2, 0.01)) == (3,)
    assert PAPER.nearest_violated_edges((0.0, 0.07)) == (2,)
    assert PAPER.nearest_violated_edges((0.0, -0.07)) == (0,)
    assert PAPER.nearest_violated_edges((0.2, 0.2)) == (1, 2)
    assert PAPER.nearest_violated_edges((-0.2, -0.2)) == (0, 3)
    assert PAPER.nearest_violated_edges((np.nan, 0.0)) == ()


def test_shrink() -> None:
    small = PAPER.shrink(0.01)
    np.testing.assert_allclose(
        small.vertices, [(-0.04, -0.04), (0.09, -0.04), (0.09, 0.04), (-0.04, 0.04)]
    )
    assert PAPER.shrink(0.0) is PAPER
    with pytest.raises(ConfigError, match="leaves nothing"):
        PAPER.shrink(0.05)
    with pytest.raises(ConfigError, match="margin=-0.01"):
        PAPER.shrink(-0.01)
    # a triangle with its corner cut: the short edge vanishes before the polygon does
    cut = SupportPolygon([(0, 0), (0.99, 0), (0.99, 0.01), (0, 1)])
    tri = cut.shrink(0.05)
    assert len(tri) == 3
    corner = 1 - 0.05 * np.sqrt(2) - 0.05
    np.testing.assert_allclose(tri.vertices, [(0.05, 0.05), (corner, 0.05), (0.05, corner)])


def test_bad_polygons() -> None:
    with pytest.raises(ConfigError, match="counter-clockwise"):
        SupportPolygon([(0, 0), (0, 1), (1, 1), (1, 0)])  # clockwise
    with pytest.raises(ConfigError, match="counter-clockwise"):
        SupportPolygon([(0, 0), (1, 0), (0.2, 0.2), (0, 1)])  # not convex
    with pytest.raises(ConfigError, match="coincide"):
        SupportPolygon([(0, 0), (1, 0), (1, 0), (0, 1)])
    with pytest.raises(ConfigError, match="k >= 3"):
        SupportPolygon([(0, 0), (1, 0)])
    with pytest.raises(ConfigError, match="finite"):
        SupportPolygon([(0, 0), (1, 0), (np.inf, 1)])
    with pytest.raises(ConfigError, match="min < max"):
        SupportPolygon.from_bounds(0.1, -0.05, -0.05, 0.05)
    with pytest.raises(ConfigError, match="pairs"):
        SupportPolygon.from_flat([0, 0, 1, 0, 1])
    with pytest.raises(ConfigError, match="wind more than once"):
        star = [(np.cos(t), np.sin(t)) for t in np.linspace(0, 4 * np.pi, 5, endpoint=False)]
        SupportPolygon(star)


coords = st.floats(-0.4, 0.4, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(x=coords, y=coords, shape=st.sampled_from([PAPER, HEXAGON]))
def test_nearest_edges_hold_the_closest_point(x: float, y: float, shape: SupportPolygon) -> None:
    p = np.array([x, y])
    edges = shape.nearest_violated_edges(p)
    if shape.contains(p):
        assert edges == ()
        return
    assert 1 <= len(edges) <= 2
    c = shape.closest_point(p)
    normals, offsets = shape.edges
    for i in edges:  # the closest point is on every reported edge line, and p violates one
        assert normals[i] @ c == pytest.approx(offsets[i], abs=1e-12)
    assert max(normals[i] @ p - offsets[i] for i in edges) > 0
    # no boundary point is closer
    rng = np.random.default_rng(0)
    verts = shape.vertices
    k = len(shape)
    for _ in range(50):
        i = rng.integers(k)
        t = rng.uniform()
        b = verts[i] + t * (verts[(i + 1) % k] - verts[i])
        assert np.linalg.norm(p - b) >= np.linalg.norm(p - c) - 1e-12
