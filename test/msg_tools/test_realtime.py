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
