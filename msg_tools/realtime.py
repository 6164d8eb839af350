"""Real-time scheduling for a node's threads: SCHED_FIFO at a priority, optionally one core,
and a CPU wake-up latency request.

A 1 kHz loop on a shared machine is late not because it computes slowly but because it waits
for a core: the recorder, the tools and everything else on the machine run in between. Under
``SCHED_FIFO`` the loop's threads preempt every normal (``SCHED_OTHER``) thread as soon as they
are woken. Every thread of the process is moved, the middleware's receive threads included (they
wake the loop when a message arrives), as ros2_control does for its control thread.

It needs the right to: root, or an rtprio limit (``ulimit -r``, ``/etc/security/limits.conf``).
Refused, the node WARNs once and runs best-effort (ros2_control's behaviour). The kernel keeps
5 % of each second for normal threads (``sched_rt_runtime_us``), so a runaway loop cannot lock
the machine.

A woken thread can also wait for its core to wake up. An idle core halts (the ``HLT`` of the
cpuidle ``haltpoll`` driver in a VM, or a deeper C-state on bare metal), and the wake-up is
then as slow as the hypervisor or the hardware is: traced here with ``perf sched`` in a
realtime run (2026-12-25), the controller's receive thread, woken when the state arrived,
waited 400-840 µs for a core while a core sat idle in 6 of the 15 answers over 1 ms of an 8 s
window. `hold_wakeup_latency` holds a request on the kernel's CPU latency QoS
(``/dev/cpu_dma_latency``, what cyclictest and tuned's latency-performance profile use): with 0
the idle loop polls instead of halting, for as long as the process keeps the request. The cost
is power: idle cores stay busy-waiting. Measured (interleaved in 1 s and 2 s phases of one
60 s realtime run of the whole system): steps answered after the next state 3.90 -> 0.75 % and
1.47 -> 0.42 %, latency p99 1022 -> 722 µs and 747 -> 661 µs; a JointState ping-pong round trip
p99 730-955 -> 330-530 µs.

Where the loop's two processes run matters as much. Left to float, the sim and the controller
move between the cores (the real-time scheduler pushes a woken FIFO thread to any core not
running one) and every move starts on cold caches: the controller's step took p50 92 µs in the
node against 18 µs in a tight loop (a 20 s realtime run, 2026-12-25; offline, sleeping 0.8 ms
between steps is enough for 70 µs, 30 µs with the wake-up latency request held). Pinned, one
core each, 55-72 µs. `loop_cores` gives a launcher one core for each (their ``cpu``); the
recorder and the tools float on what is left.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable

from msg_tools.params import ParamSpec

__all__ = ["CPU_LATENCY_DEVICE", "hold_wakeup_latency", "loop_cores", "make_realtime",
           "scheduling_specs", "wakeup_latency_in_force"]

#: The kernel's CPU latency QoS device: every cpuidle governor keeps the cores out of idle
#: states slower to leave than the lowest request held on it (a request lasts while its file is
#: open; reading it gives the value in force [µs]).
CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"
#: The longest wake-up latency a node may ask for [µs] (1 s).
MAX_WAKEUP_LATENCY_US = 1_000_000

_held: dict[str, int] = {}  # device -> the open file descriptor of this process's request


def scheduling_specs(when: str = "") -> tuple[ParamSpec, ...]:
    """The parameters of a node that can run its threads this way (read-only): ``realtime_priority``
    (default 50), ``cpu`` (default -1) and ``cpu_wakeup_latency`` (default 0); ``when`` says when
    the wake-up latency request applies (e.g. " in realtime mode")."""
    return (
        ParamSpec("realtime_priority", 50, "SCHED_FIFO priority of the node's threads, "
                  "1-99 (0: normal scheduling); refused without the right: WARN, best-effort",
                  (0, 99), read_only=True),
        ParamSpec("cpu", -1, "pin the node's threads to this core (-1: any)", (-1, 1023),
                  read_only=True),
        ParamSpec("cpu_wakeup_latency", 0, f"[µs] longest wake-up latency of an idle core{when}, "
                  f"held as a CPU latency QoS request ({CPU_LATENCY_DEVICE}) while the node runs; "
                  "0: idle cores poll instead of halting (costs power), -1: no request; refused "
                  "without write access: WARN", (-1, MAX_WAKEUP_LATENCY_US), read_only=True),
    )  # fmt: skip


def hold_wakeup_latency(us: int, device: str = CPU_LATENCY_DEVICE) -> str:
    """Hold a CPU latency QoS request of ``us`` [µs] on ``device`` for this process, replacing
    the one it holds (-1: release it). The request lasts until released or the process ends.
    Returns '' on success, else why not (nothing raised)."""
    fd = _held.get(device)
    if us < 0:
        if fd is not None:
            del _held[device]
            os.close(fd)
        return ""
    if us > MAX_WAKEUP_LATENCY_US:
        return f"cpu_wakeup_latency={us} µs refused (at most {MAX_WAKEUP_LATENCY_US})"
    try:
        if fd is None:
            fd = os.open(device, os.O_WRONLY | os.O_CLOEXEC)
            _held[device] = fd
        os.write(fd, us.to_bytes(4, sys.byteorder, signed=True))  # the binary s32 it reads
    except OSError as exc:
        if device in _held:
            os.close(_held.pop(device))
        return (f"CPU wake-up latency request of {us} µs refused ({exc}); idle cores may halt "
                f"(needs write access to {device})")
    return ""


def wakeup_latency_in_force(device: str = CPU_LATENCY_DEVICE) -> int | None:
    """The CPU wake-up latency in force on this machine [µs]: the lowest request held on
    ``device`` by any process (the kernel's default, 2000 s, when there is none), or None if it
    cannot be read."""
    try:
        with open(device, "rb") as f:
            return int.from_bytes(f.read(4), sys.byteorder, signed=True)
    except (OSError, ValueError):
        return None


def loop_cores(allowed: Iterable[int] | None = None) -> tuple[int, int] | None:
    """The cores a launcher pins the loop's two processes to: (simulator, controller),
    the last two of ``allowed`` (default: the cores this process may run on), so that core 0,
    where a machine's interrupts and housekeeping usually land, stays last to be taken on a
    larger machine; None with fewer than two."""
    cores = sorted(os.sched_getaffinity(0) if allowed is None else set(allowed))
    return (cores[-2], cores[-1]) if len(cores) >= 2 else None


def make_realtime(priority: int, cpu: int = -1, wakeup_latency: int = -1) -> str:
    """Every thread of this process under SCHED_FIFO at ``priority`` (1-99; 0: back to normal
    scheduling), pinned to core ``cpu`` (-1: any), with a CPU wake-up latency request of
    ``wakeup_latency`` [µs] (-1: none; `hold_wakeup_latency`). Returns '' on success, else why
    not (nothing raised)."""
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
    problems.append(hold_wakeup_latency(wakeup_latency))
    return "; ".join(filter(None, problems))
