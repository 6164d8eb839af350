"""The ``qp`` method: the whole support polygon, the torque limits, a minimum normal force and
the friction pyramid as one quadratic program in q̈, solved by DAQP.

For the current (q, q̇), with the ground reaction ``w = A q̈ + b (+ d̂)`` = ``[fx fy fz mx my mz]``
(:meth:`LegModel.ground_reaction_affine`, plus the disturbance estimate when it is on)::

    minimise    ½ (q̈ - q̈_cmd)ᵀ W (q̈ - q̈_cmd)          W = I ('identity') or D(q) ('inertia')
    subject to  a_i·(-my, mx) - o_i fz <= 0              each polygon edge i: a_i·p <= o_i
                -τ_max <= D q̈ + h + G <= τ_max           the effort limits
                fz >= f_min                               a minimum normal force
                fx - μ fz <= 0,  fx + μ fz >= 0           the friction pyramid
                fy - μ fz <= 0,  fy + μ fz >= 0

The edge rows are the ZMP condition ``a_i·p <= o_i`` with ``p = (-my, mx) / fz`` multiplied by
fz; that is exact (linear in q̈, no approximation) because ``fz >= f_min > 0`` is a row of the
same problem. The torque rows use the model without d̂: an estimated wrench at the sole says
nothing about which joints a push acts on.

Build and solve are separate (pink/qpsolvers style): :class:`ZmpQp` fills the matrices of one
step in place (no allocation per step), with a label per row, so tests read them;
:class:`ZmpQpSolver` hands them to a DAQP workspace that is set up once and updated afterwards,
so every solve starts from the previous active set (warm start). Every row ``r`` is affine in
q̈: ``value[r] = C[r] q̈ + c0[r]`` is a physical quantity (N·m or N) with the bounds
``value_lower[r] <= value[r] <= value_upper[r]``; DAQP sees ``lower <= C q̈ <= upper`` with
``lower = value_lower - c0`` and ``upper = value_upper - c0``, and the cost in its form
``½ xᵀ H x + gᵀ x`` with ``H = W``, ``g = -W q̈_cmd``.

Nothing here raises in the loop: a failed solve returns a :class:`QpResult` with
``solved=False`` and the reason, and the controller falls back (orthogonal projection and
clamping), counting it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from msg_tools.errors import MissingDependencyError

__all__ = [
    "QP_WEIGHTS",
    "QpResult",
    "ZmpQp",
    "ZmpQpSolver",
    "solve_dense_qp",
]


def _daqp() -> Any:
    """The DAQP module, imported on first use (only ``apc.method: qp`` needs it).

    Raises:
        MissingDependencyError: DAQP is not installed; the message says how to install it.
    """
    try:
        import daqp
    except ImportError as exc:
        raise MissingDependencyError(
            "apc.method=qp needs the QP solver DAQP, which is not installed: pip install daqp"
        ) from exc
    return daqp


#: Names of the cost weights W (``apc.qp_weight``).
QP_WEIGHTS: tuple[str, ...] = ("identity", "inertia")

#: DAQP exit flags (daqp/include/constants.h) -> reason.
EXIT_REASONS: dict[int, str] = {
    2: "soft_optimal",
    1: "optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration_limit",
    -5: "nonconvex",
    -6: "overdetermined_initial_active_set",
    -7: "time_limit",
    -8: "unsupported",
}
_FX, _FY, _FZ, _MX, _MY = 0, 1, 2, 3, 4
#: A solution may miss a bound by this much times (1 + its largest row value) and still count.
FEASIBILITY_TOL = 1e-6


def _reason(exitflag: int) -> str:
    return EXIT_REASONS.get(exitflag, f"exitflag_{exitflag}")


@dataclass(frozen=True)
class QpResult:
    """The outcome of one QP solve.

    Attributes:
        qdd: the solution (n,) [rad/s²]; the commanded acceleration when not solved.
        solved: DAQP found the optimum and it passes the feasibility check.
        status: ``'optimal'`` or why not (``'infeasible'``, ``'iteration_limit'``,
            ``'nonfinite_data'``, ``'exception:<type>'``, ``'violation'`` ...).
        exitflag: DAQP's exit flag (0 if it did not run).
        iterations: DAQP iterations (active-set changes; 0 or 1 when the warm start was right).
        active: (m,) bool, rows with a non-zero multiplier at the solution.
        violation: largest bound violation of ``qdd`` [N·m or N] (0 when feasible).
    """

    qdd: np.ndarray
    solved: bool
    status: str
    exitflag: int
    iterations: int
    active: np.ndarray
    violation: float


class ZmpQp:
    """The matrices of the ``qp`` method for one control step, filled in place by :meth:`build`.

    Row order (``m = k + 5 + n``): the k edge rows, ``fz``, the four friction rows, the n
    torque rows; :attr:`labels` names them (``edge[i]``, ``fz>=f_min``, ``fx-mu*fz<=0`` ...,
    ``tau[<joint>]``).

    Args:
        normals: (k, 2) outward edge normals ``a_i`` of the support polygon (sole frame).
        offsets: (k,) edge offsets ``o_i`` [m]: edge i is ``a_i·p = o_i``.
        effort_limits: (n,) τ_max [N·m] (> 0).
        min_normal_force: f_min [N] (> 0).
        friction_coefficient: μ [-] (> 0).
        weight: ``'identity'`` (W = I, the paper's metric) or ``'inertia'`` (W = D(q)).
        joint_names: names for the torque row labels (default ``0 .. n-1``).

    Raises:
        ValueError: inconsistent sizes, non-positive limits, unknown weight.
    """

    def __init__(
        self,
        normals: np.ndarray,
        offsets: np.ndarray,
        effort_limits: Sequence[float] | np.ndarray,
        min_normal_force: float,
        friction_coefficient: float,
        weight: str = "identity",
        joint_names: Sequence[str] | None = None,
    ) -> None:
        normals = np.asarray(normals, dtype=float)
        offsets = np.asarray(offsets, dtype=float)
        limits = np.asarray(effort_limits, dtype=float)
        k, n = normals.shape[0], limits.shape[0]
        if normals.shape != (k, 2) or offsets.shape != (k,) or k < 3:
            raise ValueError(f"normals {normals.shape} / offsets {offsets.shape}: need (k>=3, 2)")
        if not (np.all(limits > 0.0) and min_normal_force > 0.0 and friction_coefficient > 0.0):
            raise ValueError("effort limits, min_normal_force and friction_coefficient must be > 0")
        if weight not in QP_WEIGHTS:
            raise ValueError(f"weight={weight!r} must be one of {list(QP_WEIGHTS)}")
        names = [str(i) for i in range(n)] if joint_names is None else list(joint_names)
        if len(names) != n:
            raise ValueError(f"{len(names)} joint names for {n} effort limits")
        self.n, self.k = n, k
        self.m = m = k + 5 + n
        self.weight = weight
        self.friction_coefficient = mu = float(friction_coefficient)
        self.min_normal_force = float(min_normal_force)
        self.effort_limits = limits.copy()
        self.edges = slice(0, k)
        self.normal = k
        self.friction = slice(k + 1, k + 5)
        self.torques = slice(k + 5, m)
        self.labels: tuple[str, ...] = (
            *(f"edge[{i}]" for i in range(k)),
            "fz>=f_min",
            "fx-mu*fz<=0",
            "fx+mu*fz>=0",
            "fy-mu*fz<=0",
            "fy+mu*fz>=0",
            *(f"tau[{name}]" for name in names),
        )
        # Selection of the wrench rows: the first k + 5 rows are S @ w, w = A q̈ + b.
        S = np.zeros((k + 5, 6))
        S[:k, _FZ] = -offsets
        S[:k, _MX] = normals[:, 1]
        S[:k, _MY] = -normals[:, 0]
        S[k, _FZ] = 1.0
        S[k + 1, [_FX, _FZ]] = (1.0, -mu)
        S[k + 2, [_FX, _FZ]] = (1.0, mu)
        S[k + 3, [_FY, _FZ]] = (1.0, -mu)
        S[k + 4, [_FY, _FZ]] = (1.0, mu)
        self.selection = S
        self.selection.flags.writeable = False
        inf = math.inf
        self.value_lower = np.full(m, -inf)
        self.value_upper = np.full(m, inf)
        self.value_upper[:k] = 0.0
        self.value_lower[k] = self.min_normal_force
        self.value_upper[k + 1] = 0.0
        self.value_lower[k + 2] = 0.0
        self.value_upper[k + 3] = 0.0
        self.value_lower[k + 4] = 0.0
        self.value_lower[k + 5 :] = -limits
        self.value_upper[k + 5 :] = limits
        for arr in (self.value_lower, self.value_upper):
            arr.flags.writeable = False
        # Per-step data, filled in place.
        self.H = np.eye(n)
        self.g = np.zeros(n)
        self.C = np.zeros((m, n))
        self.c0 = np.zeros(m)
        self.lower = np.zeros(m)
        self.upper = np.zeros(m)
        self.qdd_cmd = np.zeros(n)
        self._wrench_rows = self.C[: k + 5]  # views: contiguous blocks of C and c0
        self._wrench_c0 = self.c0[: k + 5]
        self._values = np.zeros(m)
        self._excess = np.zeros(m)

    def build(
        self,
        qdd_cmd: np.ndarray,
        D: np.ndarray,
        nle: np.ndarray,
        A: np.ndarray,
        b: np.ndarray,
    ) -> None:
        """Fill H, g, C, c0, lower, upper for one step (in place, no allocation).

        Args:
            qdd_cmd: the commanded acceleration (n,) [rad/s²].
            D: inertia matrix (n, n); nle: h + G (n,) [N·m].
            A: (6, n), b: (6,): the ground reaction ``w = A q̈ + b`` (add d̂ to b beforehand).
        """
        np.copyto(self.qdd_cmd, qdd_cmd)
        if self.weight == "inertia":
            np.copyto(self.H, D)
        np.matmul(self.H, self.qdd_cmd, out=self.g)
        np.negative(self.g, out=self.g)
        np.matmul(self.selection, A, out=self._wrench_rows)
        np.matmul(self.selection, b, out=self._wrench_c0)
        self.C[self.torques] = D
        self.c0[self.torques] = nle
        np.subtract(self.value_lower, self.c0, out=self.lower)
        np.subtract(self.value_upper, self.c0, out=self.upper)

    # -- inspection -------------------------------------------------------------------------

    def values(self, qdd: np.ndarray) -> np.ndarray:
        """The physical row values ``C q̈ + c0`` (m,): edge functions ``fz (a_i·p - o_i)``
        [N·m], fz [N], the friction rows [N], the torques [N·m]."""
        return self.C @ np.asarray(qdd, dtype=float) + self.c0

    def violations(self, qdd: np.ndarray) -> np.ndarray:
        """(m,) how far each row of ``qdd`` is outside its bounds (0 inside) [N·m or N]."""
        v = self.values(qdd)
        return np.maximum(np.maximum(self.value_lower - v, v - self.value_upper), 0.0)

    def max_violation(self, qdd: np.ndarray) -> tuple[float, float]:
        """(largest bound violation of ``qdd``, the tolerance it is held to) [N·m or N].

        The tolerance is ``FEASIBILITY_TOL (1 + max |row value|)``. No allocation.
        """
        v, e = self._values, self._excess
        np.matmul(self.C, qdd, out=v)
        v += self.c0
        np.subtract(v, self.value_upper, out=e)
        worst = float(e.max())
        np.subtract(self.value_lower, v, out=e)
        worst = max(worst, float(e.max()), 0.0)
        np.abs(v, out=e)
        return worst, FEASIBILITY_TOL * (1.0 + float(e.max()))

    def is_feasible(self, qdd: np.ndarray) -> bool:
        """Every row within its bounds, up to the tolerance of :meth:`max_violation`."""
        worst, tol = self.max_violation(np.asarray(qdd, dtype=float))
        return worst <= tol

    def cost(self, qdd: np.ndarray) -> float:
        """``½ (q̈ - q̈_cmd)ᵀ W (q̈ - q̈_cmd)``."""
        e = np.asarray(qdd, dtype=float) - self.qdd_cmd
        return 0.5 * float(e @ self.H @ e)


class ZmpQpSolver:
    """DAQP on a :class:`ZmpQp`, warm-started from the previous solve.

    The DAQP workspace is set up on the first solve and only updated afterwards (H only when it
    changes: W = D); DAQP then starts from the last active set. After a failure the workspace is
    dropped, so the next solve starts cold.

    Args:
        qp: the problem this solver reads (its arrays, at solve time).
        warm_start: reuse the workspace and active set across solves.
        settings: DAQP settings (e.g. ``iter_limit``); defaults are DAQP's, with
            ``iter_limit=200`` (the problem has ~15 rows; more means trouble).
    """

    def __init__(self, qp: ZmpQp, warm_start: bool = True, **settings: float) -> None:
        self.qp = qp
        self.warm_start = warm_start
        self.settings = {"iter_limit": 200, **settings}
        self.solves = 0  #: solves attempted
        self.failures = 0  #: solves that returned solved=False
        self.last_status = ""
        _daqp()  # here, not in the loop: a missing solver is a configuration error (not kept:
        # a module attribute would make the solver impossible to copy, which the sweep does)
        self._model: Any = None  # daqp.Model
        self._no_active = np.zeros(qp.m, dtype=bool)

    def reset(self) -> None:
        """Forget the workspace and the active set (next solve is cold)."""
        self._model = None

    def solve(self) -> QpResult:
        """Solve the problem as :attr:`qp` holds it now. Never raises."""
        qp = self.qp
        self.solves += 1
        try:
            # A sum is NaN or inf iff an entry is (or it overflows: rejected as well).
            check = float(qp.g.sum()) + float(qp.C.sum()) + float(qp.c0.sum())
            if qp.weight == "inertia":
                check += float(qp.H.sum())
            if not math.isfinite(check):
                return self._failed("nonfinite_data", 0, 0)
            model = self._model
            if model is None or not self.warm_start:
                model = _daqp().Model()
                model.settings = self.settings
                flag, _ = model.setup(qp.H, qp.g, qp.C, qp.upper, qp.lower)
                if flag < 0:
                    self._model = None
                    return self._failed(f"setup:{_reason(flag)}", flag, 0)
                self._model = model
            else:
                flag = model.update(
                    H=qp.H if qp.weight == "inertia" else None,
                    f=qp.g,
                    A=qp.C,
                    bupper=qp.upper,
                    blower=qp.lower,
                )
                if flag < 0:
                    self._model = None
                    return self._failed(f"update:{_reason(flag)}", flag, 0)
            x, _, exitflag, info = model.solve()
        except Exception as exc:  # the 1 kHz loop never raises
            self._model = None
            return self._failed(f"exception:{type(exc).__name__}", 0, 0)
        iterations = int(info.get("iterations", 0))
        if exitflag < 1:
            self._model = None
            return self._failed(_reason(exitflag), exitflag, iterations)
        x = np.array(x, dtype=float)
        if x.shape != (qp.n,) or not math.isfinite(float(x @ x)):
            self._model = None
            return self._failed("nonfinite_solution", exitflag, iterations)
        worst, tol = qp.max_violation(x)
        if not worst <= tol:  # DAQP's own tolerances passed, ours did not
            self._model = None
            return self._failed("violation", exitflag, iterations, worst)
        lam = info.get("lam")
        active = np.not_equal(lam, 0.0) if np.shape(lam) == (qp.m,) else self._no_active.copy()
        self.last_status = "optimal"
        return QpResult(x, True, "optimal", exitflag, iterations, active, worst)

    def _failed(
        self, why: str, exitflag: int, iterations: int, violation: float = math.nan
    ) -> QpResult:
        self.failures += 1
        self.last_status = why
        return QpResult(
            self.qp.qdd_cmd.copy(),
            False,
            why,
            exitflag,
            iterations,
            self._no_active.copy(),
            violation,
        )


def solve_dense_qp(
    H: np.ndarray, g: np.ndarray, C: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> tuple[np.ndarray | None, str]:
    """One cold DAQP solve of ``min ½ xᵀHx + gᵀx  s.t.  lower <= C x <= upper``.

    Returns:
        (x, 'optimal') or (None, reason). Never raises.
    """
    try:
        daqp = _daqp()
    except MissingDependencyError:
        return None, "missing:daqp"
    try:
        x, _, exitflag, _ = daqp.solve(
            np.ascontiguousarray(H, dtype=float),
            np.ascontiguousarray(g, dtype=float),
            np.ascontiguousarray(C, dtype=float),
            np.ascontiguousarray(upper, dtype=float),
            np.ascontiguousarray(lower, dtype=float),
        )
    except Exception as exc:
        return None, f"exception:{type(exc).__name__}"
    if exitflag < 1:
        return None, _reason(exitflag)
    x = np.array(x, dtype=float)
    if not np.all(np.isfinite(x)):
        return None, "nonfinite_solution"
    return x, "optimal"
