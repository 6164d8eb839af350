"""benchmarks.wakeup: the floor of the on-time figure (ticks a loop doing nothing loses)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.sched_trace import Run
from benchmarks.wakeup import PERIOD_NS, lateness_summary, lost_tick_holders, measure, probe

MS = PERIOD_NS


def _late(n: int, events: dict[int, float]) -> np.ndarray:
    """``n`` ticks woken 20 µs late, but the ticks of ``events`` (index -> lateness [µs])."""
    late = np.full(n, 20_000, dtype=np.int64)
    for k, us in events.items():
        late[k] = int(us * 1e3)
    return late


def test_a_tick_is_lost_when_any_core_wakes_later_than_the_slack_and_counted_once() -> None:
    # Core 1 starts 3 ticks after core 0 on the same grid: tick 10 of core 0 is tick 7 of core 1.
    runs = {
        0: (100 * MS, _late(1000, {10: 900.0, 50: 700.0, 500: 2000.0})),
        1: (103 * MS, _late(1000, {7: 950.0, 200: 1200.0})),
    }
    out = lateness_summary(runs, slack_us=800.0, duration_s=1.0)
    # Covered by both: core 1's first tick to core 0's last, 997 ticks. Lost: the tick both woke
    # late on (one tick), core 1's 200 (= core 0's 203), core 0's 500; core 0's 50 is in slack.
    assert out["ticks"] == 997
    assert out["lost_ticks"] == 3
    assert out["on_time_floor"] == pytest.approx(1 - 3 / 997, abs=1e-6)
    assert out["per_core"]["0"]["over_500us_per_s"] == pytest.approx(3.0)
    assert out["per_core"]["0"]["over_1000us_per_s"] == pytest.approx(1.0)
    assert out["per_core"]["1"]["max_us"] == pytest.approx(1200.0)


def test_a_tick_outside_what_every_probe_covered_is_not_counted() -> None:
    runs = {0: (0, _late(100, {2: 5000.0})), 1: (10 * MS, _late(100, {}))}
    out = lateness_summary(runs, slack_us=500.0, duration_s=0.1)
    assert out["ticks"] == 90
    assert out["lost_ticks"] == 0


def test_the_probe_wakes_on_every_tick_of_the_grid_never_early() -> None:
    first, late = probe(0.2)
    assert first % PERIOD_NS == 0
    assert len(late) == 200
    assert late.min() >= 0  # a wake-up is measured after its tick, never before


def test_a_probe_runs_as_a_process_and_reports_every_tick() -> None:
    out = measure([0], 0.3, slack_us=800.0)
    assert out["ticks"] == 300
    assert set(out["per_core"]) == {"0"}
    assert 0.0 <= out["on_time_floor"] <= 1.0


def test_a_lost_tick_names_the_thread_that_held_its_core() -> None:
    us = 1000
    # Core 0: tick 2 (at 2 ms) woken 900 µs late, a normal thread in the kernel ran 700 µs of it;
    # tick 5 woken 1.2 ms late with nothing traced on the core (the vCPU did not run); core 1:
    # tick 3 late 800 µs, the probe itself still running from the tick before.
    runs = {0: (0, _late(10, {2: 900.0, 5: 1200.0})), 1: (0, _late(10, {3: 800.0}))}
    sched = [
        Run(0, 2000 * us, 2100 * us, 0, "swapper/0"),
        Run(0, 2100 * us, 2800 * us, 341, "tokio-rt-worker"),
        Run(0, 2800 * us, 2900 * us, 0, "swapper/0"),
        Run(1, 2900 * us, 3800 * us, 77, "python"),
    ]
    rows = lost_tick_holders(runs, sched, slack_us=750.0, probes=frozenset({77}))
    got = {(r["core"], r["late_us"]): (r["holder"], r["ran_us"]) for r in rows}
    assert got[(0, 900.0)] == ("tokio", {"idle": 200.0, "tokio": 700.0})
    assert got[(0, 1200.0)] == ("idle", {"idle": 1200.0})
    assert got[(1, 800.0)] == ("probe", {"probe": 800.0})
    assert len(rows) == 3


def test_no_probe_at_all_gives_no_floor_rather_than_an_error() -> None:
    out = lateness_summary({}, slack_us=800.0, duration_s=1.0)
    assert out["ticks"] == 0
    assert out["on_time_floor"] is None
