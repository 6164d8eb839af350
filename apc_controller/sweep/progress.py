"""What the sweep tells a person while it runs: a progress bar on a terminal, plain lines else.

The bar (redrawn in place, :class:`~apc_controller.status_line.StatusLine`) and the lines (one
every ``interval`` s, for logs and batch jobs) carry the same numbers (:class:`SweepStatus`): trials
done out of the expected total, the rate of this run, the time left, the points done and the
best controllers so far by mean found force. The total is an estimate (each search stops when
its bracket closes): finished points count their trials, the others the mean of the finished
ones (at least one more than they have run).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TextIO

from apc_controller.status_line import StatusLine

__all__ = ["Progress", "SweepStatus", "format_bar", "format_line", "log"]


def log(message: str) -> None:
    """One line of the sweep's own output on stdout."""
    print(f"[apc_sweep] {message}", flush=True)


@dataclass(frozen=True)
class SweepStatus:
    """Where a sweep is.

    Attributes:
        trials_done: trials with a result (those of earlier runs included).
        trials_expected: estimated trials of the whole map (>= trials_done).
        trials_resumed: trials taken from earlier runs.
        points_done: (controller, phase, direction) searches finished; points_total: all.
        elapsed: [s] since this run started its first trial.
        best: up to three (controller, mean found force [N]) of the finished points, best first.
    """

    trials_done: int
    trials_expected: int
    trials_resumed: int
    points_done: int
    points_total: int
    elapsed: float
    best: tuple[tuple[str, float], ...] = ()

    @property
    def rate(self) -> float:
        """Trials per second of this run (resumed trials not counted) [1/s]."""
        run = self.trials_done - self.trials_resumed
        return run / self.elapsed if self.elapsed > 0 and run > 0 else 0.0

    @property
    def eta(self) -> float:
        """Estimated time left [s] (inf before the first trial of this run)."""
        left = max(0, self.trials_expected - self.trials_done)
        return left / self.rate if self.rate > 0 else (0.0 if left == 0 else math.inf)


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


def _best(status: SweepStatus) -> str:
    if not status.best:
        return ""
    return "best " + ", ".join(f"{name} {force:.2f} N" for name, force in status.best)


def format_line(status: SweepStatus) -> str:
    """The plain progress line (no terminal control characters)."""
    s = status
    parts = [
        f"{s.trials_done}/~{s.trials_expected} trials",
        f"{s.points_done}/{s.points_total} points",
        f"{s.rate:.2f} trials/s",
        f"ETA {_duration(s.eta)}",
    ]
    if s.trials_resumed:
        parts.append(f"{s.trials_resumed} resumed")
    best = _best(s)
    return ", ".join(parts + ([best] if best else []))


def format_bar(status: SweepStatus, width: int = 100) -> str:
    """The bar line, at most ``width`` characters: ``[####....] 123/~1970 2.9/s ETA 9m12s``."""
    s = status
    frac = s.trials_done / s.trials_expected if s.trials_expected else 1.0
    text = (
        f" {s.trials_done}/~{s.trials_expected} ({s.points_done}/{s.points_total} pts) "
        f"{s.rate:.2f}/s ETA {_duration(s.eta)}"
    )
    best = _best(s)
    if best:
        text += f" | {best}"
    cells = max(10, min(30, width - len(text) - 2))
    filled = int(round(cells * min(1.0, frac)))
    line = "[" + "#" * filled + "." * (cells - filled) + "]" + text
    return line[:width]


class Progress(StatusLine):
    """Shows a sweep's :class:`SweepStatus`: a bar on a terminal, lines otherwise (arguments
    and errors: :class:`~apc_controller.status_line.StatusLine`, less its ``prefix``)."""

    def __init__(
        self,
        stream: TextIO | None = None,
        mode: str = "auto",
        interval: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__("apc_sweep", stream, mode, interval, clock)

    def update(self, status: SweepStatus, force: bool = False) -> None:
        """Show ``status`` if it is time to (``force``: now)."""
        if self.due(force):
            live = format_bar(status, self.width()) if self.live else None
            self.show(format_line(status), live, force=True)

    def close(self, status: SweepStatus | None = None) -> None:  # type: ignore[override]
        """Show the last status (if given) and end the bar's line."""
        if status is not None:
            self.update(status, force=True)
        super().close()
