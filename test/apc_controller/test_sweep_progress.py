"""apc_sweep's progress: a bar on a terminal, plain lines at an interval otherwise."""

from __future__ import annotations

import io

from apc_controller.sweep.progress import Progress, SweepStatus, format_bar, format_line

STATUS = SweepStatus(trials_done=120, trials_expected=400, trials_resumed=20, points_done=10,
                     points_total=40, elapsed=50.0, best=(("qp", 10.5), ("id", 9.25)))  # fmt: skip


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


class _Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_status_numbers():
    assert STATUS.rate == 2.0  # 100 trials of this run in 50 s
    assert STATUS.eta == 140.0  # 280 left at 2/s


def test_line_and_bar_say_done_total_rate_eta_and_best():
    line = format_line(STATUS)
    for part in ("120/~400 trials", "10/40 points", "2.00 trials/s", "ETA 2m20s", "20 resumed",
                 "best qp 10.50 N, id 9.25 N"):  # fmt: skip
        assert part in line, (part, line)
    bar = format_bar(STATUS, width=120)
    assert bar.startswith("[#") and "120/~400" in bar and "ETA 2m20s" in bar and "qp" in bar
    assert len(format_bar(STATUS, width=60)) <= 60


def test_a_terminal_gets_a_bar_redrawn_in_place_a_pipe_gets_lines_at_the_interval():
    clock = _Clock()
    tty = _Terminal()
    bar = Progress(tty, clock=clock)
    assert bar.mode == "bar"
    bar.update(STATUS)
    bar.message("dashboard: http://127.0.0.1:1234/status")
    bar.close(STATUS)
    text = tty.getvalue()
    assert text.startswith("\r[") and text.endswith("\n")
    assert "\r\033[K[apc_sweep] dashboard" in text  # the bar erased, the line stays

    pipe = io.StringIO()
    lines = Progress(pipe, interval=10.0, clock=clock)
    assert lines.mode == "lines"
    for t in (0.0, 3.0, 9.0, 10.5, 12.0):
        clock.now = t
        lines.update(STATUS)
    assert pipe.getvalue().count("\n") == 2  # at 0 and 10.5 s
    assert "\r" not in pipe.getvalue() and "\033" not in pipe.getvalue()
    off = io.StringIO()
    Progress(off, mode="off").update(STATUS, force=True)
    assert off.getvalue() == ""
