"""apc_controller.child: runs a module as ``python -m`` would, and dies with its parent."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path


def test_runs_the_module_with_its_arguments_and_exit_code(tmp_path: Path) -> None:
    data = tmp_path / "x.json"
    data.write_text('{"b": 1, "a": [2, 3]}')
    out = subprocess.run([sys.executable, "-m", "apc_controller.child", "json.tool",
                          "--sort-keys", "--compact", str(data)],
                         capture_output=True, text=True, timeout=30)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == '{"a":[2,3],"b":1}'
    bad = subprocess.run([sys.executable, "-m", "apc_controller.child", "json.tool",
                          str(tmp_path / "missing.json")], capture_output=True, timeout=30)
    assert bad.returncode != 0
    usage = subprocess.run([sys.executable, "-m", "apc_controller.child"],
                           capture_output=True, text=True, timeout=30)  # fmt: skip
    assert usage.returncode == 2 and "usage" in usage.stderr


def test_the_child_gets_sigterm_when_its_parent_is_killed(tmp_path: Path) -> None:
    """A parent starts a child that waits for SIGTERM; the parent is SIGKILLed."""
    marker, ready = tmp_path / "got_sigterm", tmp_path / "ready"
    waiter = tmp_path / "waiter.py"
    waiter.write_text(
        "import signal, sys, time\n"
        f"signal.signal(signal.SIGTERM, lambda *a: (open({str(marker)!r}, 'w').close(),"
        " sys.exit(0)))\n"
        f"open({str(ready)!r}, 'w').close()\n"
        "time.sleep(30)\n"
    )
    parent_code = (
        "import os, subprocess, sys, time\n"
        "env = dict(os.environ, APC_PARENT_PID=str(os.getpid()))\n"
        f"p = subprocess.Popen([sys.executable, '-m', 'apc_controller.child', 'waiter'],"
        f" env=env, cwd={str(tmp_path)!r})\n"
        "print(p.pid, flush=True)\n"
        "time.sleep(30)\n"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), *sys.path]))
    parent = subprocess.Popen([sys.executable, "-c", parent_code], env=env,
                              stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        child_pid = int(parent.stdout.readline())
        deadline = time.monotonic() + 30.0
        while not ready.exists() and time.monotonic() < deadline:  # past prctl, handler set
            time.sleep(0.02)
        assert ready.exists()
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 10.0
        while not marker.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert marker.exists(), "the child did not get SIGTERM when its parent died"
    finally:
        parent.kill()
        try:
            os.kill(child_pid, signal.SIGKILL)
        except (OSError, UnboundLocalError):
            pass
