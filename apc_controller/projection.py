"""Acceleration projection onto ZMP-planes (the paper's Eq. 18-21) and its variants.

The paper's projection is the nearest point, in the Euclidean metric of acceleration space, on
the plane(s) ``W x + w0 = 0``::

    q̈* = argmin_x ‖x - q̈‖²  s.t.  W x + w0 = 0
        = q̈ - Wᵀ (W Wᵀ)⁻¹ (W q̈ + w0)          (Lagrange multipliers, Eq. 21)

With a positive-definite metric M (``argmin (x - q̈)ᵀ M (x - q̈)``) the same formula holds with
``Wᵀ`` replaced by ``M⁻¹ Wᵀ``: ``q̈* = q̈ - M⁻¹Wᵀ (W M⁻¹ Wᵀ)⁻¹ (W q̈ + w0)``; with M = D(q) this is
Gauss's least constraint (the ``inertia_weighted`` variant): since ``Δτ = D Δq̈``,
``Δq̈ᵀ D Δq̈ = Δτᵀ D⁻¹ Δτ``, the smallest torque change in the D⁻¹ norm. The constraint rows are
orthonormalised (Gram-Schmidt in the M⁻¹ inner product) first, so dependent rows (parallel
planes, a row repeated) and vanishing normals are dropped instead of producing NaN.

Methods (:data:`METHODS`, the names of the ``apc.method`` parameter):

- ``orthogonal``: the paper, Euclidean metric (:func:`project_onto_planes`).
- ``scaled``: Kondak's other method, ``q̈* = s q̈`` (:func:`project_scaled`; the exact rule is
  in its docstring), falling back to ``orthogonal`` when no scale in [0, 1] works.
- ``inertia_weighted``: the metric D(q) (:func:`project_inertia_weighted`), Cholesky solves.
- ``qp``: here, the planes as inequalities ``W x + w0 <= 0`` solved by DAQP
  (:func:`project_qp_planes`); the controller's ``qp`` method solves the full problem of
  :mod:`apc_controller.zmp_qp` (polygon, torque limits, normal force, friction) instead.

The dispatcher :func:`project` maps a method name to its function.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = [
    "METHODS",
    "SCALE_RANGE",
    "ProjectionResult",
    "project",
    "project_inertia_weighted",
    "project_onto_planes",
    "project_qp_planes",
    "project_scaled",
]

#: The scales ``s`` the ``scaled`` method accepts: it shrinks the command, never reverses or
#: amplifies it.
SCALE_RANGE: tuple[float, float] = (0.0, 1.0)


@dataclass(frozen=True)
class ProjectionResult:
    """The outcome of a projection.

    Attributes:
        qdd: the projected acceleration (n,) [rad/s²] (the input unchanged if nothing could be
            projected).
        residual: ``max |W qdd + w0|`` over all given rows after projection (0 when every
            plane is met; > 0 when rows were inconsistent, e.g. distinct parallel planes).
        rank: number of independent rows used.
        degenerate: fewer independent rows than given (dependent or vanishing normals).
        fallback: ``''`` when the method itself produced ``qdd``; otherwise why it fell back
            to the orthogonal projection (e.g. ``'scaled:no_scale_in_range'``).
        scale: the scale ``s`` of the ``scaled`` method (NaN for the others).
    """

    qdd: np.ndarray
    residual: float
    rank: int
    degenerate: bool
    fallback: str = ""
    scale: float = math.nan


def project_onto_planes(
    qdd: np.ndarray,
    W: np.ndarray,
    w0: np.ndarray,
    metric: np.ndarray | None = None,
    rtol: float = 1e-9,
    atol: float = 1e-12,
) -> ProjectionResult:
    """Nearest point to ``qdd`` on the intersection of the planes ``W x + w0 = 0``.

    Args:
        qdd: the acceleration to project (n,) [rad/s²].
        W: plane normals (k, n), one row per plane (k = 1 or 2 for the paper).
        w0: plane offsets (k,).
        metric: optional symmetric positive-definite M (n, n) of the distance
            ``(x - qdd)ᵀ M (x - qdd)``; ``None`` for the Euclidean metric (the paper).
        rtol: a row whose component independent of the previous rows is below ``rtol`` times
            the largest row norm is dropped as dependent.
        atol: rows with a norm below ``atol`` are dropped as vanishing.

    Returns:
        :class:`ProjectionResult`. Never NaN for finite inputs; non-finite inputs return
        ``qdd`` unchanged, flagged degenerate with an infinite residual.
    """
    qdd = np.asarray(qdd, dtype=float)
    W = np.atleast_2d(np.asarray(W, dtype=float))
    w0 = np.atleast_1d(np.asarray(w0, dtype=float))
    k = W.shape[0]
    if metric is None and k <= 2:
        fast = _euclidean_small(qdd, W, w0, rtol, atol)
        if fast is not None:
            return fast
    if not (np.isfinite(W).all() and np.isfinite(w0).all() and np.isfinite(qdd).all()):
        return ProjectionResult(qdd.copy(), math.inf, 0, True)

    if metric is None:
        MinvWt = W.T  # (n, k)
    else:
        try:
            L = np.linalg.cholesky(metric)
        except np.linalg.LinAlgError:
            return ProjectionResult(qdd.copy(), math.inf, 0, True)
        MinvWt = np.linalg.solve(L.T, np.linalg.solve(L, W.T))

    # Gram-Schmidt in the inner product <a, b> = a M⁻¹ bᵀ: rows u_j with <u_i, u_j> = δ_ij.
    gram = W @ MinvWt  # (k, k), <w_i, w_j>
    scale = math.sqrt(max(float(np.max(np.diag(gram))), 0.0))
    basis: list[int] = []  # indices of kept rows
    coeffs: list[np.ndarray] = []  # u_j = coeffs[j] @ W (coefficients over the original rows)
    for i in range(k):
        c = np.zeros(k)
        c[i] = 1.0
        for cj in coeffs:
            c -= (cj @ gram[:, i]) * cj
        norm2 = float(c @ gram @ c)
        norm = math.sqrt(norm2) if norm2 > 0.0 else 0.0
        if norm <= atol or norm <= rtol * scale:
            continue
        coeffs.append(c / norm)
        basis.append(i)

    rank = len(basis)
    if rank == 0:
        residual = float(np.max(np.abs(W @ qdd + w0)))
        return ProjectionResult(qdd.copy(), residual, 0, True)

    C = np.array(coeffs)  # (rank, k): U = C W, U M⁻¹ Uᵀ = I
    violation = C @ (W @ qdd + w0)  # (rank,)
    out = qdd - MinvWt @ (C.T @ violation)
    residual = float(np.max(np.abs(W @ out + w0)))
    return ProjectionResult(out, residual, rank, rank < k)


def _euclidean_small(
    qdd: np.ndarray, W: np.ndarray, w0: np.ndarray, rtol: float, atol: float
) -> ProjectionResult | None:
    """Closed form for one or two well-conditioned rows in the Euclidean metric (the paper's
    case, once per active control step); ``None`` hands over to the general path."""
    r = (W @ qdd + w0).tolist()  # violations; NaN/inf propagate from W, w0 or qdd
    if W.shape[0] == 1:
        w = W[0]
        lam = _small_solve([[float(w @ w)]], r, rtol, atol)
        if lam is None:
            return None
        out = qdd - lam[0] * w
        return ProjectionResult(out, abs(float(w @ out) + float(w0[0])), 1, False)
    lam = _small_solve((W @ W.T).tolist(), r, rtol, atol)
    if lam is None:
        return None
    out = qdd - (lam[0] * W[0] + lam[1] * W[1])
    residual = float(np.max(np.abs(W @ out + w0)))
    return ProjectionResult(out, residual, 2, False)


def project_scaled(
    qdd: np.ndarray,
    W: np.ndarray,
    w0: np.ndarray,
    fallback: tuple[np.ndarray, np.ndarray] | None = None,
) -> ProjectionResult:
    """Kondak's scaling: the command shrunk along itself until its tip meets the ZMP-plane(s).

    Rule: the rows are read as inequalities ``W x + w0 <= 0`` (for edge planes: the ZMP inside
    each edge, :meth:`ZmpMap.edge_plane` is positive outside) and ::

        q̈* = s q̈,   s = max { s in [0, 1] : s (W q̈) + w0 <= 0 for every row }

    Every row is affine in s, so s is the upper end of an interval: with ``c = W q̈``,
    ``s <= -w0_i / c_i`` for ``c_i > 0``, ``s >= -w0_i / c_i`` for ``c_i < 0``, and ``w0_i <= 0``
    is needed for ``c_i = 0``. For one violated plane this is ``s = -w0 / (w·q̈)``: the tip on
    the plane. For two violated planes (a corner) it is ``s = min(s_1, s_2)``: the model ZMP
    moves along a straight segment from the zero-acceleration ZMP (s = 0) to the commanded one
    (s = 1), and stops where it first crosses an edge; it lies on that plane and inside the
    other. Given all edges of a convex polygon (what the controller passes) the result is the
    largest scale whose ZMP is in the polygon.

    Degenerate cases fall back to :func:`project_onto_planes` (orthogonal) onto ``fallback``
    (the controller passes the nearest violated edges), or, without it, onto the rows ``qdd``
    violates, with ``fallback`` set to the reason: ``'scaled:nonfinite'`` (NaN/inf input or
    scale) or ``'scaled:no_scale_in_range'`` (the interval misses [0, 1], e.g. even q̈ = 0
    puts the ZMP outside: no scale of the command helps).

    Args:
        qdd: the commanded acceleration (n,) [rad/s²].
        W: (k, n) and
        w0: (k,): inequality rows, positive when violated.
        fallback: (W_f, w0_f) planes for the orthogonal fallback.

    Returns:
        :class:`ProjectionResult` with ``scale = s``, ``rank`` 1 (0 if nothing binds: the
        command already satisfies every row and is returned unchanged, ``s = 1``), and
        ``residual`` the largest remaining violation ``max(0, max(W q̈* + w0))``.
    """
    qdd = np.asarray(qdd, dtype=float)
    W = np.atleast_2d(np.asarray(W, dtype=float))
    w0 = np.atleast_1d(np.asarray(w0, dtype=float))
    c = (W @ qdd).tolist()
    d = w0.tolist()
    low, high = SCALE_RANGE
    binding = -1
    why = ""
    for i, (ci, di) in enumerate(zip(c, d, strict=True)):
        if not (math.isfinite(ci) and math.isfinite(di)):
            why = "scaled:nonfinite"
            break
        if ci > 0.0:
            s_i = -di / ci
            if s_i < high:
                high, binding = s_i, i
        elif ci < 0.0:
            low = max(low, -di / ci)
        elif di > 0.0:
            low = math.inf  # violated whatever the scale
    if not why and not (math.isfinite(high) and low <= high):
        why = "scaled:no_scale_in_range"
    if why:
        if fallback is None:
            viol = W @ qdd + w0
            keep = viol > 0.0
            Wf, w0f = (W[keep], w0[keep]) if keep.any() else (W, w0)
        else:
            Wf, w0f = np.atleast_2d(fallback[0]), np.atleast_1d(fallback[1])
        res = project_onto_planes(qdd, Wf, w0f)
        return ProjectionResult(res.qdd, res.residual, res.rank, res.degenerate, why, math.nan)
    out = high * qdd
    residual = max(0.0, float(np.max(W @ out + w0)))
    return ProjectionResult(out, residual, 1 if binding >= 0 else 0, False, "", high)


def project_inertia_weighted(
    qdd: np.ndarray,
    W: np.ndarray,
    w0: np.ndarray,
    D: np.ndarray,
    rtol: float = 1e-9,
    atol: float = 1e-12,
) -> ProjectionResult:
    """Gauss's least constraint: ``argmin (x - q̈)ᵀ D (x - q̈)  s.t.  W x + w0 = 0``.

    Closed form with the Cholesky factor ``D = L Lᵀ`` (no inverse is formed)::

        Y = L⁻¹ Wᵀ,  G = Yᵀ Y = W D⁻¹ Wᵀ,  λ = G⁻¹ (W q̈ + w0),  x = q̈ - L⁻ᵀ (Y λ)

    The torque change ``D (x - q̈) = -Wᵀ λ`` is the smallest in the D⁻¹ norm. One or two
    well-conditioned rows take this path; otherwise (dependent rows, more rows) the general
    :func:`project_onto_planes` with ``metric=D`` does the same with Gram-Schmidt.

    Args:
        qdd: (n,) [rad/s²]; W: (k, n); w0: (k,); D: (n, n) symmetric positive definite.

    Returns:
        :class:`ProjectionResult`; a D that is not positive definite returns ``qdd``
        unchanged, flagged degenerate with an infinite residual.
    """
    qdd = np.asarray(qdd, dtype=float)
    W = np.atleast_2d(np.asarray(W, dtype=float))
    w0 = np.atleast_1d(np.asarray(w0, dtype=float))
    k = W.shape[0]
    if k <= 2:
        try:
            L = np.linalg.cholesky(D)
        except np.linalg.LinAlgError:
            return ProjectionResult(qdd.copy(), math.inf, 0, True)
        Y = np.linalg.solve(L, W.T)  # (n, k)
        r = (W @ qdd + w0).tolist()
        G = (Y.T @ Y).tolist()
        lam = _small_solve(G, r, rtol, atol)
        if lam is not None:
            out = qdd - np.linalg.solve(L.T, Y @ np.array(lam))
            residual = float(np.max(np.abs(W @ out + w0)))
            if math.isfinite(residual):
                return ProjectionResult(out, residual, k, False)
    return project_onto_planes(qdd, W, w0, metric=D, rtol=rtol, atol=atol)


def _small_solve(
    G: list[list[float]], r: list[float], rtol: float, atol: float
) -> list[float] | None:
    """λ = G⁻¹ r for a 1x1 or 2x2 Gram matrix of well-conditioned rows, else ``None``."""
    if len(r) == 1:
        g = G[0][0]
        if not (math.isfinite(g) and math.isfinite(r[0])) or g <= atol * atol:
            return None
        return [r[0] / g]
    (g00, g01), (_, g11) = G
    if not all(math.isfinite(x) for x in (g00, g01, g11, r[0], r[1])):
        return None
    det = g00 * g11 - g01 * g01
    limit = max(atol, rtol * math.sqrt(max(g00, g11))) ** 2
    if not (g00 > 0.0 and g11 > 0.0 and det / g00 > limit and det / g11 > limit):
        return None
    return [(g11 * r[0] - g01 * r[1]) / det, (g00 * r[1] - g01 * r[0]) / det]


def project_qp_planes(
    qdd: np.ndarray, W: np.ndarray, w0: np.ndarray, metric: np.ndarray | None = None
) -> ProjectionResult:
    """``argmin ½ (x - q̈)ᵀ M (x - q̈)  s.t.  W x + w0 <= 0`` by DAQP (M = I by default).

    The planes as inequalities only (what :func:`project` does for ``'qp'``); the controller's
    ``qp`` method adds torque limits, normal force and friction (:mod:`apc_controller.zmp_qp`).
    A solver failure falls back to the orthogonal projection onto the violated rows, with
    ``fallback='qp:<why>'``; nothing raises.
    """
    from apc_controller.zmp_qp import solve_dense_qp  # noqa: PLC0415 (zmp_qp imports this module)

    qdd = np.asarray(qdd, dtype=float)
    W = np.atleast_2d(np.asarray(W, dtype=float))
    w0 = np.atleast_1d(np.asarray(w0, dtype=float))
    H = np.eye(qdd.shape[0]) if metric is None else np.asarray(metric, dtype=float)
    x, why = solve_dense_qp(H, -(H @ qdd), W, np.full(w0.shape, -math.inf), -w0)
    if x is None:
        viol = W @ qdd + w0
        keep = viol > 0.0
        if not keep.any():
            return ProjectionResult(qdd.copy(), 0.0, 0, False, f"qp:{why}")
        res = project_onto_planes(qdd, W[keep], w0[keep])
        return ProjectionResult(res.qdd, res.residual, res.rank, res.degenerate, f"qp:{why}")
    residual = max(0.0, float(np.max(W @ x + w0)))
    return ProjectionResult(x, residual, W.shape[0], False)


ProjectionMethod = Callable[..., ProjectionResult]

#: method name -> function(qdd, W, w0, **context); :class:`ControllerConfig` validates
#: ``apc.method`` against the keys. Context: ``D`` (inertia matrix) for ``inertia_weighted``,
#: ``fallback`` (planes) for ``scaled``; unused context is ignored.
METHODS: dict[str, ProjectionMethod] = {
    "orthogonal": lambda qdd, W, w0, **_: project_onto_planes(qdd, W, w0),
    "scaled": lambda qdd, W, w0, fallback=None, **_: project_scaled(qdd, W, w0, fallback),
    "inertia_weighted": lambda qdd, W, w0, D, **_: project_inertia_weighted(qdd, W, w0, D),
    "qp": lambda qdd, W, w0, **_: project_qp_planes(qdd, W, w0),
}


def project(
    method: str, qdd: np.ndarray, W: np.ndarray, w0: np.ndarray, **context: object
) -> ProjectionResult:
    """Project with the named method (``context`` carries e.g. ``D`` for metric variants).

    Raises:
        KeyError: unknown method (configs validate the name before this is reached).
    """
    return METHODS[method](qdd, W, w0, **context)
