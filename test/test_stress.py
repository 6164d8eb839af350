"""Stress runs, outside `make test` (``make stress``: ``pytest -m stress``): whole bags and clean
stops, many times over, with one core of the machine kept busy by another process.

- 20 short apc_bringup runs back to back: every bag whole (read by rosbags, `bag_check.holes`).
- The four nodes started by hand and stopped by SIGINT in quick succession, in every order of
  the four: no node logs FATAL or a traceback, every one exits cleanly.
"""

from __future__ import annotations

import itertools
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from bag_check import holes
from ros_process import NodeProcess, TopicProbe, console_script
from rosgraph_msgs.msg import Clock
from scenario_files import short_scenario

pytestmark = [pytest.mark.ros, pytest.mark.stress]

REPO = Path(__file__).resolve().parents[1]
RUNS = 20


@pytest.fixture
def busy_core() -> Iterator[None]:
    """One core kept busy by another process for the duration of the test."""
    proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        yield
    finally:
        proc.kill()
        proc.wait()


def test_twenty_short_bringup_runs_under_load_leave_whole_bags(
    tmp_path, ros_env, domain_id, busy_core
):
    scenario = short_scenario(tmp_path, duration=0.5, start=0.2)
    failures = []
    for k in range(RUNS):
        out = tmp_path / f"run{k}"
        started = time.monotonic()
        result = subprocess.run(
            [console_script("apc_bringup"), str(scenario), "--output", str(out),
             "--domain-id", str(domain_id)],
            env=ros_env, capture_output=True, text=True, timeout=300)
        problems = holes(out / "bag") if result.returncode == 0 else [result.stderr[-2000:]]
        print(f"run {k}: rc={result.returncode} {time.monotonic() - started:.1f} s "
              f"{'whole' if not problems else problems}")
        if problems:
            failures.append((k, problems))
    assert not failures, failures


def _node(name: str, args: list[str], env: dict[str, str], log_dir: Path) -> NodeProcess:
    return NodeProcess([console_script(name), *args], env, log_dir, name)


@pytest.mark.parametrize("order", list(itertools.permutations(
    ["apc_sim", "apc_controller", "apc_disturbance", "apc_record"])), ids="-".join)
def test_nodes_stopped_in_any_order_log_no_fatal_nor_traceback(
    order, tmp_path, ros_env, domain_id, busy_core
):
    paper = str(REPO / "config" / "paper_squat.yaml")
    nodes = {
        "apc_sim": _node("apc_sim", ["--ros-args", "--params-file", paper], ros_env, tmp_path),
        "apc_controller": _node("apc_controller", ["--ros-args", "--params-file", paper, "-p",
                                                   "use_sim_time:=true"], ros_env, tmp_path),
        "apc_disturbance": _node("apc_disturbance", ["--ros-args", "-p", "use_sim_time:=true"],
                                 ros_env, tmp_path),
        "apc_record": _node("apc_record", ["-o", str(tmp_path / "bag")], ros_env, tmp_path),
    }
    try:
        with TopicProbe(domain_id) as probe:
            probe.subscribe("/clock", Clock, 10)
            running = probe.spin_until(
                lambda: any(m.clock.nanosec > 100_000_000 or m.clock.sec
                            for m in probe.messages["/clock"]), 60.0)
            assert running, {n: p.output()[-1000:] for n, p in nodes.items()}
        time.sleep(0.2)  # the loop runs: stop it mid-flight
        for name in order:  # SIGINT to each, in quick succession
            nodes[name].proc.send_signal(2)
            time.sleep(0.05)
        codes = {name: nodes[name].stop() for name in order}
    finally:
        for proc in nodes.values():
            proc.stop()
    for name, proc in nodes.items():
        log = proc.log_path.read_text(errors="replace")
        assert "Traceback" not in log and "FATAL" not in log, f"{name}:\n{log[-3000:]}"
    assert all(c in (0, -2, 130) for c in codes.values()), codes
