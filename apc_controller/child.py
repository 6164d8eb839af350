"""Run a node module as a child process that stops when the process that started it dies.

``python -m apc_controller.child <module> [args...]`` runs ``<module>`` as ``__main__`` (as
``python -m <module>`` would), after asking the kernel to send this process SIGTERM when its
parent dies (Linux ``prctl(PR_SET_PDEATHSIG)``; the parent gives its pid in
``APC_PARENT_PID``). `apc_bringup` starts its nodes this way: if it is killed with SIGKILL,
which it cannot catch, its nodes still get a SIGTERM and stop cleanly (the recorder finalizes
its bag) instead of running on as orphans. Elsewhere than Linux the module just runs.
"""

from __future__ import annotations

import ctypes
import os
import runpy
import signal
import sys

PR_SET_PDEATHSIG = 1  # linux/prctl.h
#: The parent's pid, set by the parent: reading getppid() here could already give the reaper's.
PARENT_PID_ENV = "APC_PARENT_PID"


def die_with_parent(parent_pid: int, sig: int = signal.SIGTERM) -> bool:
    """Ask for ``sig`` when the parent dies; True if set. If the parent (``parent_pid``) is
    already gone, the signal is sent to ourselves right away (the request came too late)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    if os.getppid() != parent_pid:  # reparented before prctl: the parent has died already
        os.kill(os.getpid(), sig)
    return True


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0].startswith("-"):
        print("usage: python -m apc_controller.child <module> [args...]", file=sys.stderr)
        sys.exit(2)
    parent = os.environ.get(PARENT_PID_ENV, "")
    die_with_parent(int(parent) if parent.isdigit() else os.getppid())
    module, rest = args[0], args[1:]
    sys.argv = [module, *rest]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
