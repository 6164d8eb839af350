"""What a long command tells a person while it runs: one line redrawn in place on a terminal,
plain lines at an interval otherwise (logs, CI, batch jobs).

`apc_sweep` (trials done, rate, time left) and `apc_bringup` (sim time, real-time factor, pushes
applied) both show their status through :class:`StatusLine`; each formats its own numbers.
"""

from __future__ import annotations

import math
import shutil
import sys
import time
from collections.abc import Callable
from typing import TextIO

__all__ = ["LIVE_INTERVAL", "MODES", "StatusLine"]

LIVE_INTERVAL = 0.25  #: [s] between two redraws of the live line
#: ``auto``: the live line on a terminal, plain lines otherwise; ``bar``: the live line;
#: ``lines``: plain lines; ``off``: nothing.
MODES = ("auto", "bar", "lines", "off")


class StatusLine:
    """A status shown on ``stream``, at most every `LIVE_INTERVAL` (live) or ``interval`` s.

    Args:
        prefix: the program's name, written as ``[prefix]`` before each plain line.
        stream: where (default stderr, so that stdout stays the program's result lines).
        mode: one of `MODES`.
        interval: [s] between two plain lines (> 0).
        clock: monotonic time [s] (tests pass their own).

    Raises:
        ValueError: an unknown mode or a bad interval.
    """

    def __init__(
        self,
        prefix: str,
        stream: TextIO | None = None,
        mode: str = "auto",
        interval: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode={mode!r} must be one of {list(MODES)}")
        if not interval > 0:
            raise ValueError(f"interval={interval} must be > 0 s")
        self.prefix = prefix
        self.stream = stream if stream is not None else sys.stderr
        if mode == "auto":
            isatty = getattr(self.stream, "isatty", None)
            mode = "bar" if isatty is not None and isatty() else "lines"
        self.mode = mode
        self.interval = float(interval)
        self._clock = clock
        self._last = -math.inf
        self._drawn = False

    @property
    def live(self) -> bool:
        """True if the status is one line redrawn in place."""
        return self.mode == "bar"

    @staticmethod
    def width() -> int:
        """Characters the live line may use."""
        return shutil.get_terminal_size((100, 20)).columns - 1

    def due(self, force: bool = False) -> bool:
        """True if a `show` now would be written (``force``: always, unless off)."""
        if self.mode == "off":
            return False
        wait = LIVE_INTERVAL if self.live else self.interval
        return force or self._clock() - self._last >= wait

    def message(self, text: str) -> None:
        """A line that stays (start, a link, the end); the live line is redrawn below it."""
        if self.mode == "off":
            return
        if self._drawn:  # erase the live line; the next show draws it again
            self.stream.write("\r\033[K")
            self._drawn = False
        self.stream.write(f"[{self.prefix}] {text}\n")
        self.stream.flush()

    def show(self, line: str, live: str | None = None, force: bool = False) -> None:
        """Show the status if it is time to (``force``: now): ``line`` as a plain line, or
        ``live`` (default ``line``, cut to `width`) redrawn in place."""
        if not self.due(force):
            return
        self._last = self._clock()
        if self.live:
            width = self.width()
            self.stream.write("\r" + (line if live is None else live)[:width].ljust(width))
            self._drawn = True
        else:
            self.stream.write(f"[{self.prefix}] {line}\n")
        self.stream.flush()

    def close(self) -> None:
        """End the live line (the next output starts on a line of its own)."""
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False
