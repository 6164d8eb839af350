"""Helpers for tests that start real ROS 2 processes and watch real topics.

`NodeProcess` runs one console script as a child process (its output goes to a log file the test
can print on failure); `TopicProbe` is an in-process node on a private `Context` that collects
messages and waits on conditions, spinning instead of sleeping.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from msg_tools.watcher import Watcher

BIN = Path(sys.executable).parent


def held_by_step(changes: Iterable[tuple[int, Any]], last: int) -> dict[int, Any]:
    """A topic published on change (the sim's ``/sim/applied_wrench``) as its value on each
    step ``0..last``: ``changes`` are (step, value) pairs in any order, a repeated step holding
    one value; steps before the first change are left out."""
    table = dict(sorted(changes, key=lambda c: c[0]))
    out: dict[int, Any] = {}
    for k in range(last + 1):
        if k in table:
            out[k] = table[k]
        elif k - 1 in out:
            out[k] = out[k - 1]
    return out


def console_script(name: str) -> str:
    """Path of a console script installed in this venv (``apc_sim``, ``apc_controller``, ...)."""
    path = BIN / name
    if not path.exists():
        raise FileNotFoundError(f"{path} missing: is the package installed (pip install -e .)?")
    return str(path)


class NodeProcess:
    """One child process with its output in a log file; stopped with SIGINT, then SIGKILL."""

    def __init__(self, args: list[str], env: dict[str, str], log_dir: Path, name: str) -> None:
        self.name = name
        self.args = args
        self.log_path = log_dir / f"{name}.log"
        log_dir.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            args, env=env, stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True
        )

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def wait_for_output(self, text: str, timeout: float = 30.0) -> bool:
        """Wait until ``text`` is in the output (True), or the process ended or the time ran
        out (False)."""
        deadline = time.monotonic() + timeout
        while text not in self.output():
            if not self.alive() or time.monotonic() > deadline:
                return text in self.output()
            time.sleep(0.05)
        return True

    def assert_refused(self, reason: str, timeout: float = 20.0) -> None:
        """The node refused its parameters at start-up: exit code 2, ``reason`` in its output."""
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.stop(signal.SIGABRT)  # PYTHONFAULTHANDLER: its Python stacks go to the log
            raise AssertionError(f"{self.name} still running {timeout:g} s after it was "
                                 f"started with parameters to refuse:\n{self.output()}") from None
        assert self.proc.returncode == 2, self.output()
        assert reason in self.output(), self.output()
        self.stop()

    def stop(self, sig: int = signal.SIGINT, timeout: float = 5.0) -> int:
        """Stop the process (SIGINT by default) and return its exit code."""
        if self.alive():
            os.killpg(self.proc.pid, sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout)
        self._log.close()
        return self.proc.returncode

    def __enter__(self) -> NodeProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def cpu_latency_in_force() -> int | None:
    """The CPU latency QoS value in force on this machine [µs] (the lowest request held on
    ``/dev/cpu_dma_latency``), or None if it cannot be read or written here."""
    from msg_tools.realtime import CPU_LATENCY_DEVICE, wakeup_latency_in_force

    if not os.access(CPU_LATENCY_DEVICE, os.R_OK | os.W_OK):
        return None
    return wakeup_latency_in_force()


class TopicProbe(Watcher):
    """An in-process node on a private context and domain that records messages per topic."""

    def __init__(self, domain_id: int, name: str = "probe") -> None:
        super().__init__(name, domain_id)
        self.messages: dict[str, list[Any]] = defaultdict(list)

    def subscribe(self, topic: str, msg_type: type, qos: Any = 1000) -> None:
        self.node.create_subscription(msg_type, topic, self.messages[topic].append, qos)

    def spin_until(self, condition: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``condition()`` is true or ``timeout`` [s] passes; returns the condition."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return condition()

    def call(self, srv_type: type, name: str, request: Any, timeout: float = 10.0) -> Any:
        """Call a service by name and wait for its response (None on timeout)."""
        return self.call_client(self.node.create_client(srv_type, name), request, timeout)

    def __enter__(self) -> TopicProbe:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
