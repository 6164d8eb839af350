"""SupportPolygon: the convex area the ZMP must stay in, in the sole frame."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from msg_tools.errors import ConfigError

__all__ = ["SupportPolygon"]

_EPS = 1e-12


def _clip(poly: list[tuple[float, float]], a: np.ndarray, off: float) -> list[tuple[float, float]]:
    """Sutherland-Hodgman: keep the part of a convex polygon where a·p <= off."""
    out: list[tuple[float, float]] = []
    k = len(poly)
    for i in range(k):
        p, q = poly[i], poly[(i + 1) % k]
        sp = a[0] * p[0] + a[1] * p[1] - off
        sq = a[0] * q[0] + a[1] * q[1] - off
        if sp <= 0.0:
            out.append(p)
        if (sp < 0.0 < sq) or (sq < 0.0 < sp):
            t = sp / (sp - sq)
            out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
    return out


class SupportPolygon:
    """A convex polygon given by its vertices in counter-clockwise order [m], sole frame.

    Edge i runs from vertex i to vertex i+1; its outward unit normal ``normals[i]`` and offset
    ``offsets[i]`` describe the half-plane ``normals[i]·p <= offsets[i]`` the polygon lies in.

    Args:
        vertices: (k, 2), k >= 3, counter-clockwise, strictly convex (no repeated or
            collinear vertices).

    Raises:
        ConfigError: not finite, fewer than 3 vertices, not counter-clockwise or not convex.
    """

    def __init__(self, vertices: Sequence[Sequence[float]] | np.ndarray) -> None:
        v = np.array(vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3:
            raise ConfigError(f"support polygon: vertices of shape {v.shape} must be (k >= 3, 2)")
        if not np.all(np.isfinite(v)):
            raise ConfigError(f"support polygon: vertices {v.tolist()} must be finite")
        k = v.shape[0]
        d = np.roll(v, -1, axis=0) - v
        lengths = np.hypot(d[:, 0], d[:, 1])
        for i in range(k):
            if lengths[i] <= _EPS:
                raise ConfigError(f"support polygon: vertices {i} and {(i + 1) % k} coincide")
        for i in range(k):
            j = (i + 1) % k
            cross = d[i, 0] * d[j, 1] - d[i, 1] * d[j, 0]
            if cross <= _EPS * lengths[i] * lengths[j]:
                raise ConfigError(
                    f"support polygon: turn at vertex {j} is {cross:.3g} (must be > 0: "
                    "vertices counter-clockwise, strictly convex)"
                )
        # A polygon that turns left at every vertex could still wind twice: check the angle sum.
        angles = np.arctan2(d[:, 1], d[:, 0])
        turns = np.mod(np.roll(angles, -1) - angles, 2.0 * math.pi)
        if abs(turns.sum() - 2.0 * math.pi) > 1e-9:
            raise ConfigError("support polygon: vertices wind more than once (not convex)")
        self._vertices = v
        self._vertices.flags.writeable = False
        normals = np.column_stack((d[:, 1], -d[:, 0])) / lengths[:, None]
        self._normals = normals
        self._normals.flags.writeable = False
        self._offsets = np.einsum("ij,ij->i", normals, v)
        self._offsets.flags.writeable = False
        # Plain floats for the per-step tests (faster than numpy on 4 edges).
        self._edge_list = [
            (float(normals[i, 0]), float(normals[i, 1]), float(self._offsets[i])) for i in range(k)
        ]
        self._vertex_list = [(float(x), float(y)) for x, y in v]

    @classmethod
    def from_bounds(cls, x_min: float, x_max: float, y_min: float, y_max: float) -> SupportPolygon:
        """The axis-aligned rectangle [x_min, x_max] × [y_min, y_max] [m] (paper Eq. 22)."""
        if not (x_min < x_max and y_min < y_max):
            raise ConfigError(
                f"support polygon bounds x=[{x_min}, {x_max}], y=[{y_min}, {y_max}] must have "
                "min < max"
            )
        return cls([(x_min, y_min), (x_max, y_min), (x_max, y_max), (x_min, y_max)])

    @classmethod
    def from_flat(cls, values: Sequence[float]) -> SupportPolygon:
        """From ``[x0, y0, x1, y1, ...]`` (the ROS parameter layout)."""
        values = list(values)
        if len(values) % 2:
            raise ConfigError(f"support polygon: {len(values)} numbers must be x, y pairs")
        return cls(np.reshape(np.array(values, dtype=float), (-1, 2)))

    def to_flat(self) -> list[float]:
        """``[x0, y0, x1, y1, ...]``."""
        return [float(x) for x in self._vertices.reshape(-1)]

    @property
    def vertices(self) -> np.ndarray:
        """(k, 2) [m], counter-clockwise."""
        return self._vertices

    @property
    def normals(self) -> np.ndarray:
        """(k, 2) outward unit normals of the edges."""
        return self._normals

    @property
    def offsets(self) -> np.ndarray:
        """(k,) [m]: edge i is the line ``normals[i]·p = offsets[i]``."""
        return self._offsets

    @property
    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """(normals (k, 2), offsets (k,))."""
        return self._normals, self._offsets

    def __len__(self) -> int:
        return len(self._vertex_list)

    def __repr__(self) -> str:
        return f"SupportPolygon({self._vertices.tolist()})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SupportPolygon):
            return NotImplemented
        return self._vertices.shape == other._vertices.shape and bool(
            np.all(self._vertices == other._vertices)
        )

    def __hash__(self) -> int:
        return hash(self._vertices.tobytes())

    def area(self) -> float:
        """Area [m²] (shoelace)."""
        x, y = self._vertices[:, 0], self._vertices[:, 1]
        return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))

    def shrink(self, margin: float) -> SupportPolygon:
        """The polygon with every edge moved inwards by ``margin`` [m] (>= 0).

        Edges that vanish are dropped (the result is the intersection of the moved half-planes).

        Raises:
            ConfigError: negative margin, or nothing with positive area is left.
        """
        margin = float(margin)
        if not (margin >= 0.0 and math.isfinite(margin)):
            raise ConfigError(f"margin={margin} must be >= 0 and finite")
        if margin == 0.0:
            return self
        lo = self._vertices.min(axis=0) - 1.0
        hi = self._vertices.max(axis=0) + 1.0
        poly = [(lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])]
        for a, off in zip(self._normals, self._offsets, strict=True):
            poly = _clip(poly, a, off - margin)
            if not poly:
                break
        # Drop repeated vertices (edges that shrank to a point) and collinear ones.
        cleaned: list[tuple[float, float]] = []
        for p in poly:
            if not cleaned or math.hypot(p[0] - cleaned[-1][0], p[1] - cleaned[-1][1]) > 1e-12:
                cleaned.append(p)
        if (
            len(cleaned) > 1
            and math.hypot(cleaned[0][0] - cleaned[-1][0], cleaned[0][1] - cleaned[-1][1]) <= 1e-12
        ):
            cleaned.pop()
        kept = []
        k = len(cleaned)
        for i in range(k):
            p0, p1, p2 = cleaned[i - 1], cleaned[i], cleaned[(i + 1) % k]
            cross = (p1[0] - p0[0]) * (p2[1] - p1[1]) - (p1[1] - p0[1]) * (p2[0] - p1[0])
            if cross > 1e-15:
                kept.append(p1)
        if len(kept) < 3:
            raise ConfigError(
                f"margin={margin} leaves nothing of the support polygon {self._vertices.tolist()}"
            )
        return SupportPolygon(kept)

    def contains(self, p: Sequence[float] | np.ndarray, tol: float = 0.0) -> bool:
        """Whether ``p`` (2,) [m] is inside or on the boundary (within ``tol`` [m])."""
        x, y = float(p[0]), float(p[1])
        for ax, ay, off in self._edge_list:
            if not ax * x + ay * y <= off + tol:  # NaN is outside
                return False
        return True

    def signed_distances(self, p: Sequence[float] | np.ndarray) -> np.ndarray:
        """``normals·p - offsets`` (k,) [m]: > 0 outside edge i."""
        return self._normals @ np.asarray(p, dtype=float) - self._offsets

    def closest_point(self, p: Sequence[float] | np.ndarray) -> np.ndarray:
        """The point of the polygon nearest to ``p`` (``p`` itself inside) (2,) [m]."""
        if self.contains(p):
            return np.array([float(p[0]), float(p[1])])
        _, point, _ = self._nearest_boundary(float(p[0]), float(p[1]))
        return np.array(point)

    def _nearest_boundary(self, x: float, y: float) -> tuple[int, tuple[float, float], float]:
        """(edge index, closest point on the boundary, segment parameter t in [0, 1])."""
        best = (math.inf, 0, (0.0, 0.0), 0.0)
        vs = self._vertex_list
        k = len(vs)
        for i in range(k):
            (x0, y0), (x1, y1) = vs[i], vs[(i + 1) % k]
            dx, dy = x1 - x0, y1 - y0
            t = ((x - x0) * dx + (y - y0) * dy) / (dx * dx + dy * dy)
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            cx, cy = x0 + t * dx, y0 + t * dy
            dist2 = (x - cx) ** 2 + (y - cy) ** 2
            if dist2 < best[0]:
                best = (dist2, i, (cx, cy), t)
        return best[1], best[2], best[3]

    def nearest_violated_edges(self, p: Sequence[float] | np.ndarray) -> tuple[int, ...]:
        """The edges active at the point of the polygon nearest to ``p`` (Fig. 5).

        Returns:
            ``()`` if ``p`` is inside (or on the boundary); one edge index if the nearest point
            is inside an edge; the two edges meeting there (sorted) if it is a vertex. For a
            rectangle this is the paper's rule: the x-edge, the y-edge, or both.
        """
        x, y = float(p[0]), float(p[1])
        if not (math.isfinite(x) and math.isfinite(y)) or self.contains((x, y)):
            return ()
        i, _, t = self._nearest_boundary(x, y)
        k = len(self._vertex_list)
        if t <= 0.0:
            return tuple(sorted(((i - 1) % k, i)))
        if t >= 1.0:
            return tuple(sorted((i, (i + 1) % k)))
        return (i,)
