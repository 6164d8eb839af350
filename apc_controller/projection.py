"""Acceleration projection onto ZMP-planes (the paper's Eq. 18-21), in closed form.

The paper's projection is the nearest point, in the Euclidean metric of acceleration space, on
the plane(s) ``W x + w0 = 0``::

    q̈* = argmin_x ‖x - q̈‖²  s.t.  W x + w0 = 0
        = q̈ - Wᵀ (W Wᵀ)⁻¹ (W q̈ + w0)          (Lagrange multipliers, Eq. 21)

With a positive-definite metric M (``argmin (x - q̈)ᵀ M (x - q̈)``) the same formula holds with
``Wᵀ`` replaced by ``M⁻¹ Wᵀ``: ``q̈* = q̈ - M⁻¹Wᵀ (W M⁻¹ Wᵀ)⁻¹ (W q̈ + w0)``; with M = D(q) this is
Gauss's least constraint (the ``inertia_weighted`` variant). The constraint rows are
orthonormalised (Gram-Schmidt in the M⁻¹ inner product) first, so dependent rows (parallel
planes, a row repeated) and vanishing normals are dropped instead of producing NaN.

The dispatcher :func:`project` maps a method name to its function; variants register in
:data:`METHODS`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["METHODS", "ProjectionResult", "project", "project_onto_planes"]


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
    """

    qdd: np.ndarray
    residual: float
    rank: int
    degenerate: bool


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
        ww = float(w @ w)
        if not (math.isfinite(ww) and math.isfinite(r[0])) or ww <= atol * atol:
            return None
        out = qdd - (r[0] / ww) * w
        return ProjectionResult(out, abs(float(w @ out) + float(w0[0])), 1, False)
    (g00, g01), (_, g11) = (W @ W.T).tolist()
    if not all(math.isfinite(x) for x in (g00, g01, g11, r[0], r[1])):
        return None
    det = g00 * g11 - g01 * g01
    limit = max(atol, rtol * math.sqrt(max(g00, g11))) ** 2
    # component of each row independent of the other, squared: det / g_jj
    if not (g00 > 0.0 and g11 > 0.0 and det / g00 > limit and det / g11 > limit):
        return None
    lam0 = (g11 * r[0] - g01 * r[1]) / det
    lam1 = (g00 * r[1] - g01 * r[0]) / det
    out = qdd - (lam0 * W[0] + lam1 * W[1])
    residual = float(np.max(np.abs(W @ out + w0)))
    return ProjectionResult(out, residual, 2, False)


ProjectionMethod = Callable[..., ProjectionResult]

#: method name -> function(qdd, W, w0, **context). Issue 8 adds ``scaled``,
#: ``inertia_weighted`` (metric=D) and ``qp`` here; :class:`ControllerConfig` validates against
#: the keys.
METHODS: dict[str, ProjectionMethod] = {
    "orthogonal": lambda qdd, W, w0, **_: project_onto_planes(qdd, W, w0),
}


def project(
    method: str, qdd: np.ndarray, W: np.ndarray, w0: np.ndarray, **context: object
) -> ProjectionResult:
    """Project with the named method (``context`` carries e.g. ``D`` for metric variants).

    Raises:
        KeyError: unknown method (configs validate the name before this is reached).
    """
    return METHODS[method](qdd, W, w0, **context)
