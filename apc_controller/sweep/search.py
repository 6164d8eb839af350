"""The bisection for the largest survived force of one (controller, phase, direction).

Survival is searched on the force grid ``i × resolution``. :func:`bisection` is the search as a
generator: it yields the grid index it wants simulated and is sent that trial's verdict, so the
same search runs one trial at a time wherever the trials run (:func:`find_max_force` drives it
with a function; the sweep's driver with trials on the cluster, and from the trial file on a
resume).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator
from dataclasses import dataclass

from apc_controller.survival import SurvivalVerdict

__all__ = ["PointResult", "Search", "bisection", "find_max_force"]


@dataclass
class PointResult:
    """The largest survived force of one (controller, phase, direction).

    Attributes:
        force: largest survived force on the grid [N] (0 if even no push fails).
        fail_force: the failing force just above (``force + resolution``) [N]; None if every
            force up to ``max_force`` survived (``capped``).
        verdict: verdict at ``force``; fail_verdict: at ``fail_force`` (None if capped).
        trials: number of simulated pushes, forces tried in order.
        capped: ``max_force`` survived.
        baseline_failed: the run without a push already fails (force 0 reported).
    """

    force: float
    fail_force: float | None
    verdict: SurvivalVerdict
    fail_verdict: SurvivalVerdict | None
    trials: list[float]
    capped: bool = False
    baseline_failed: bool = False


#: A running search: yields grid indices, is sent their verdicts, returns the result.
Search = Generator[int, SurvivalVerdict, PointResult]


def bisection(
    bound: float,
    resolution: float,
    bracket_factor: float = 3.0,
    max_force: float = 200.0,
) -> Search:
    """Bisection on the force grid ``i × resolution`` for the largest survived force.

    Starts from ``[0, ceil(bracket_factor × bound / resolution)]`` and doubles the upper end
    while it survives (up to ``max_force``), then halves the bracket until the surviving and
    the failing index are neighbours. Survival is assumed to be monotonic in the force between
    tried points (every reported pair was simulated). Each index is asked for once.

    Args:
        bound: capture-point bound [N] of this point (sets the first bracket).
        resolution: grid step [N].
        bracket_factor: first upper end = this × bound.
        max_force: largest force tried [N].

    Yields:
        The grid index to simulate next (force = index × resolution [N]); send its verdict.

    Returns:
        The point's result (as ``StopIteration.value``).
    """
    verdicts: dict[int, SurvivalVerdict] = {}
    tried: list[float] = []

    def test(i: int) -> Generator[int, SurvivalVerdict, SurvivalVerdict]:
        if i not in verdicts:
            tried.append(i * resolution)
            verdicts[i] = yield i
        return verdicts[i]

    base = yield from test(0)
    if not base.survived:
        return PointResult(0.0, 0.0, base, base, tried, baseline_failed=True)
    top = max(1, int(math.floor(max_force / resolution + 1e-9)))
    lo = 0
    hi = min(top, max(1, int(math.ceil(bracket_factor * bound / resolution - 1e-9))))
    while (yield from test(hi)).survived:
        lo = hi
        if hi >= top:
            return PointResult(hi * resolution, None, verdicts[hi], None, tried, capped=True)
        hi = min(top, 2 * hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if (yield from test(mid)).survived:
            lo = mid
        else:
            hi = mid
    return PointResult(lo * resolution, hi * resolution, verdicts[lo], verdicts[hi], tried)


def find_max_force(
    trial: Callable[[float], SurvivalVerdict],
    bound: float,
    resolution: float,
    bracket_factor: float = 3.0,
    max_force: float = 200.0,
) -> PointResult:
    """:func:`bisection` with the trials run by ``trial`` (force magnitude [N] -> verdict)."""
    search = bisection(bound, resolution, bracket_factor, max_force)
    try:
        index = next(search)
        while True:
            index = search.send(trial(index * resolution))
    except StopIteration as done:
        return done.value
