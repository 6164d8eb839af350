"""msg_tools.realtime: every thread of the process under SCHED_FIFO at the priority asked, the
middleware's too (threads named as Fast DDS names them), or all back to normal scheduling.

Leaving Fast DDS's event, discovery and watchdog threads normal was tried (2026-12-21): 88.7 %
of steps on time against 96.0 % with all under SCHED_FIFO in the one pair of 20 s realtime
runs the host allowed before it slowed both down (a normal thread holding a lock that a
SCHED_FIFO one waits for is the likely cost). Run in a child process: the test process itself
must not become real-time."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

CHILD = r"""
import json, os, threading
from msg_tools.realtime import make_realtime

ready, stop, tids = threading.Barrier(5), threading.Event(), {}

def named(name):
    tid = threading.get_native_id()
    with open(f"/proc/self/task/{tid}/comm", "w") as f:
        f.write(name)
    tids[name] = tid
    ready.wait()
    stop.wait()

threads = [threading.Thread(target=named, args=(n,))
           for n in ("dds.ev.0", "dds.shm.7411", "dds.udp.7410", "dds.shm.wdog")]
for t in threads:
    t.start()
ready.wait()
tids["main"] = threading.get_native_id()
problem = "; ".join(filter(None, (make_realtime(int(p))
                                  for p in os.environ["PRIORITY"].split(","))))
out = {"problem": problem,
       "policy": {n: os.sched_getscheduler(t) for n, t in tids.items()},
       "priority": {n: os.sched_getparam(t).sched_priority for n, t in tids.items()}}
stop.set()
for t in threads:
    t.join()
print(json.dumps(out))
"""


def run_child(env: dict[str, str], *priorities: int) -> dict:
    """make_realtime with each of ``priorities`` in turn, in a child process (environment
    ``env``) with four threads named as Fast DDS names its own: what policy and priority each
    thread has then."""
    env = dict(env, PRIORITY=",".join(map(str, priorities)))
    result = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True,
                            timeout=30, env=env, cwd=REPO)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def test_every_thread_of_the_process_is_fifo_at_the_priority_asked(ros_env):
    out = run_child(ros_env, 20)
    if out["problem"]:
        pytest.skip(f"SCHED_FIFO not allowed here: {out['problem']}")
    assert set(out["policy"].values()) == {os.SCHED_FIFO}, out
    assert set(out["priority"].values()) == {20}, out


def test_priority_0_puts_every_thread_back_to_normal_scheduling(ros_env):
    out = run_child(ros_env, 20, 0)
    if out["problem"]:
        pytest.skip(f"SCHED_FIFO not allowed here: {out['problem']}")
    assert set(out["policy"].values()) == {os.SCHED_OTHER}, out


# -- the wake-up latency request -----------------------------------------------------------------

LATENCY_CHILD = r"""
import json
from msg_tools.realtime import hold_wakeup_latency, wakeup_latency_in_force as in_force

before = in_force()
problem = hold_wakeup_latency(0)
held = in_force()
again = hold_wakeup_latency(0)  # asked again (the sim re-applies its scheduling): one request
released = hold_wakeup_latency(-1)
print(json.dumps({"problem": problem, "again": again, "released": released, "before": before,
                  "held": held, "after": in_force()}))
"""


def test_a_binary_s32_is_written_and_asking_again_replaces_the_request(tmp_path):
    from msg_tools import realtime

    device = tmp_path / "cpu_dma_latency"
    device.write_bytes(b"")
    try:
        assert realtime.hold_wakeup_latency(250, str(device)) == ""
        assert realtime.hold_wakeup_latency(40, str(device)) == ""
        # The kernel reads each write as one request value (a regular file keeps both).
        assert device.read_bytes() == (250).to_bytes(4, sys.byteorder, signed=True) + (
            40).to_bytes(4, sys.byteorder, signed=True)
        assert list(realtime._held) == [str(device)]  # one open request, replaced
    finally:
        assert realtime.hold_wakeup_latency(-1, str(device)) == ""
    assert str(device) not in realtime._held


def test_a_refused_request_says_why_and_raises_nothing(tmp_path):
    from msg_tools import realtime

    device = tmp_path / "no" / "cpu_dma_latency"
    why = realtime.hold_wakeup_latency(0, str(device))
    assert "refused" in why and str(device) in why, why
    assert str(device) not in realtime._held
    too_long = realtime.hold_wakeup_latency(realtime.MAX_WAKEUP_LATENCY_US + 1)
    assert "cpu_wakeup_latency=1000001" in too_long, too_long


def test_the_kernel_keeps_idle_cores_polling_while_the_request_is_held(ros_env):
    """On the real device (in a child process: the request is machine-wide while held)."""
    from msg_tools.realtime import CPU_LATENCY_DEVICE

    if not os.access(CPU_LATENCY_DEVICE, os.W_OK):
        pytest.skip(f"{CPU_LATENCY_DEVICE} not writable here")
    result = subprocess.run([sys.executable, "-c", LATENCY_CHILD], capture_output=True,
                            text=True, timeout=30, env=ros_env, cwd=REPO)
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout)
    assert out["problem"] == out["again"] == out["released"] == "", out
    if out["before"] == 0:
        pytest.skip("another process holds a 0 µs request: nothing to tell apart")
    assert out["held"] == 0, out
    assert out["after"] == out["before"], out


# -- where a launcher puts the loop --------------------------------------------------------------


def test_the_loop_gets_the_last_two_cores_one_each():
    from msg_tools.realtime import loop_cores

    assert loop_cores({0, 1}) == (0, 1)  # this machine's two: the sim on 0, the controller on 1
    assert loop_cores([7, 0, 5, 2]) == (5, 7)  # core 0 last to be taken on a larger machine
    assert loop_cores({3}) is None and loop_cores(()) is None  # nothing to give each its own
    mine = sorted(os.sched_getaffinity(0))
    assert loop_cores() == (tuple(mine[-2:]) if len(mine) >= 2 else None)
