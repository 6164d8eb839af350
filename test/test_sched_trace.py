"""benchmarks.sched_trace: the causes it names for a late state, on a trace built here."""

from __future__ import annotations

from benchmarks.sched_trace import attribute, late_states, parse_perf_script

MAIN, RECEIVE, OTHER, RECORDER = 100, 200, 300, 400
US = 1000  # ns


def _lines(timeline: dict[int, list[tuple[int, int, int]]],
           wakes: list[tuple[int, int]]) -> list[str]:
    """``perf script`` lines for per-core ``(start µs, end µs, tid)`` runs in order (gaps: the
    idle task, tid 0) and ``(time µs, tid)`` wake-ups."""
    events = []  # (time µs, cpu, prev tid, next tid)
    for cpu, runs in timeline.items():
        t, prev = 0, 0
        for start, end, tid in runs:
            if start > t and prev != 0:
                events.append((t, cpu, prev, 0))
                prev = 0
            events.append((start, cpu, prev, tid))
            t, prev = end, tid
        events.append((t, cpu, prev, 0))
    lines = [f"[{cpu:03d}]  {t * 1e-6:.9f}:       sched:sched_switch: prev_comm=t{prev} "
             f"prev_pid={prev} prev_prio=49 prev_state=S ==> next_comm=t{nxt} next_pid={nxt} "
             "next_prio=49" for t, cpu, prev, nxt in sorted(events)]
    lines += [f"[000]  {t * 1e-6:.9f}:       sched:sched_waking: comm=t{tid} pid={tid} prio=49 "
              "target_cpu=001" for t, tid in wakes]
    return lines


def test_each_late_state_gets_the_cause_the_trace_shows():
    timeline = {
        0: [(900, 1950, OTHER),  # 1: the receive thread waits 900 µs, core 1 idle meanwhile
            (1950, 2000, RECEIVE), (2000, 2300, MAIN),
            (10000, 10050, RECEIVE), (10060, 11500, MAIN),  # 2: the main thread runs 1440 µs
            (19900, 20600, OTHER), (20600, 20650, RECEIVE), (20650, 20900, MAIN)],  # 3
        1: [(19950, 20620, RECORDER)],  # 3: both cores busy while the receive thread waits
    }
    wakes = [(1000, RECEIVE), (10000, RECEIVE), (20000, RECEIVE)]
    runs, woken = parse_perf_script(_lines(timeline, wakes))
    assert [r.tid for r in runs if r.cpu == 1] == [RECORDER]
    late = [(1000 * US, 1900 * US, 2300 * US), (10000 * US, 10900 * US, 11500 * US),
            (20000 * US, 20800 * US, 20900 * US)]
    rows = attribute(late, runs, woken, MAIN, RECEIVE)
    assert [r["cause"] for r in rows] == [
        "receive waited, a core idle", "controller ran long", "receive waited, cores busy"]
    assert rows[0]["receive_wait_us"] == 950.0 and rows[0]["idle_core_us"] == 950.0
    assert rows[1]["main_longest_run_us"] == 1440.0 and rows[1]["receive_wait_us"] == 0.0
    assert rows[2]["receive_wait_us"] == 600.0 and rows[2]["idle_core_us"] < 100.0


def test_a_main_thread_kept_from_a_core_and_an_early_next_state_are_told_apart():
    timeline = {
        0: [(1000, 1050, RECEIVE), (1050, 1900, OTHER), (1900, 2200, MAIN),  # 1
            (10000, 10050, RECEIVE), (10060, 10400, MAIN)],  # 2: answered in 400 µs
        1: [(1000, 1950, RECORDER)],
    }
    wakes = [(1000, RECEIVE), (1060, MAIN), (10000, RECEIVE), (10055, MAIN)]
    runs, woken = parse_perf_script(_lines(timeline, wakes))
    late = [(1000 * US, 2000 * US, 2200 * US), (10000 * US, 10300 * US, 10400 * US)]
    rows = attribute(late, runs, woken, MAIN, RECEIVE)
    assert [r["cause"] for r in rows] == ["main waited, cores busy", "next state early"]
    assert rows[0]["main_wait_us"] == 840.0 and rows[0]["receive_wait_us"] == 0.0


def test_late_states_are_those_answered_after_the_next_state():
    states = {0: (1000, 0), 1: (2000, 0), 2: (3000, 0), 3: (4000, 0)}
    commands = {0: (1500, 0), 1: (3100, 0), 3: (4100, 0)}  # 1: after state 2; 2: no answer
    assert late_states(states, commands) == [(2000, 3000, 3100)]
