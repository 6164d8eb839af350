"""Real-time scheduling for a node's threads: SCHED_FIFO at a priority, optionally one core.

A 1 kHz loop on a shared machine is late not because it computes slowly but because it waits
for a core: the recorder, the tools and everything else on the machine run in between. Under
``SCHED_FIFO`` the loop's threads preempt every normal (``SCHED_OTHER``) thread as soon as they
are woken. Every thread of the process is moved, the middleware's receive threads included (they
wake the loop when a message arrives), as ros2_control does for its control thread.

It needs the right to: root, or an rtprio limit (``ulimit -r``, ``/etc/security/limits.conf``).
Refused, the node WARNs once and runs best-effort (ros2_control's behaviour). The kernel keeps
5 % of each second for normal threads (``sched_rt_runtime_us``), so a runaway loop cannot lock
the machine.
"""

from __future__ import annotations

import os

from msg_tools.params import ParamSpec

__all__ = ["make_realtime", "scheduling_specs"]


def scheduling_specs(when: str = "") -> tuple[ParamSpec, ParamSpec]:
    """The parameters of a node that can run its threads this way (read-only): ``realtime_priority``
    (default 50) and ``cpu`` (default -1); ``when`` says when they apply (e.g. " in realtime
    mode")."""
    return (
        ParamSpec("realtime_priority", 50, f"SCHED_FIFO priority of the node's threads{when}, "
                  "1-99 (0: normal scheduling); refused without the right: WARN, best-effort",
                  (0, 99), read_only=True),
        ParamSpec("cpu", -1, "pin the node's threads to this core (-1: any)", (-1, 1023),
                  read_only=True),
    )  # fmt: skip


def make_realtime(priority: int, cpu: int = -1) -> str:
    """Every thread of this process under SCHED_FIFO at ``priority`` (1-99; 0: back to normal
    scheduling), pinned to core ``cpu`` (-1: any). Returns '' on success, else why not
    (nothing raised)."""
    problems = []
    tids = [int(t) for t in os.listdir("/proc/self/task")] if os.path.isdir("/proc/self/task") \
        else [0]
    try:
        policy = os.SCHED_FIFO if priority > 0 else os.SCHED_OTHER
        param = os.sched_param(priority if priority > 0 else 0)
        for tid in tids:
            os.sched_setscheduler(tid, policy, param)
    except (OSError, AttributeError) as exc:
        if priority > 0:
            problems.append(f"SCHED_FIFO priority {priority} refused ({exc}); running "
                            "best-effort (needs root or an rtprio limit)")
    if cpu >= 0:
        try:
            for tid in tids:
                os.sched_setaffinity(tid, {cpu})
        except (OSError, AttributeError) as exc:
            problems.append(f"pinning to core {cpu} refused ({exc})")
    return "; ".join(problems)
