"""apc_push against real apc_sim + apc_disturbance processes: exit codes and printed reasons.

The simulator starts paused: it still publishes /clock (every 0.1 s), so the disturbance node sees
a running simulator and a push is scheduled from the next step; no controller is needed.
"""

from __future__ import annotations

import subprocess
from typing import Any

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from ros_process import TopicProbe, console_script
from test_disturbance_node import disturbance_process
from test_sim_node import sim_process

from sim_bridge.push_cli import EXIT_NO_NODE, EXIT_OK, EXIT_REFUSED, build_parser

pytestmark = pytest.mark.ros


def apc_push(ros_env: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    """Run apc_push to completion."""
    return subprocess.run(
        [console_script("apc_push"), *args],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=30.0,
    )


def apc_push_many(ros_env: dict[str, str], runs: dict[str, list[str]]) -> dict[str, Any]:
    """Several apc_push at once (service discovery takes seconds here, most of each run);
    returns ``{name: (returncode, stdout, stderr)}``."""
    procs = {
        name: subprocess.Popen(
            [console_script("apc_push"), *args],
            env=ros_env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for name, args in runs.items()
    }
    out = {}
    for name, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=30.0)
        out[name] = (proc.returncode, stdout, stderr)
    return out


def sees_simulator(probe: TopicProbe) -> bool:
    """The disturbance node's diagnostics say that a simulator is running."""
    return any(
        s.name == "disturbance: pushes"
        and any(kv.key == "sim_running" and kv.value == "true" for kv in s.values)
        for array in probe.messages["/diagnostics"]
        for s in array.status
    )


def test_apc_push_exits_zero_for_a_valid_push_and_non_zero_with_the_reason(
    ros_env, domain_id, tmp_path
):
    with (
        TopicProbe(domain_id) as probe,
        sim_process(ros_env, tmp_path, start_paused=True) as sim,
        disturbance_process(ros_env, tmp_path) as dist,
    ):
        probe.subscribe("/diagnostics", DiagnosticArray)
        assert probe.spin_until(lambda: sees_simulator(probe), 15.0), dist.output()
        ok = apc_push(
            ros_env, "--link", "trunk", "--force", "2", "0", "0", "--duration", "0.125",
            "--timeout", "10",
        )  # fmt: skip
        assert ok.returncode == EXIT_OK, ok.stdout + ok.stderr + dist.output()
        assert "pushing 'trunk' with [2.0, 0.0, 0.0] N" in ok.stdout
        assert "steps [1, 126)" in ok.stdout  # paused at step 0: from the next step

        # Refused at the parameter stage: they change nothing, so they may run concurrently.
        bad = {
            "unknown link": (["--link", "nose", "--force", "1", "0", "0"], "unknown link 'nose'"),
            "over limit": (["--link", "waist", "--force", "0", "50", "0"], "exceeds max_force"),
            "not finite": (["--link", "waist", "--force", "nan", "0", "0"], "must be finite"),
            "zero duration": (["--link", "waist", "--force", "1", "0", "0"], "push.duration"),
        }
        runs = {
            what: [*args, "--duration", "0" if what == "zero duration" else "0.125"]
            for what, (args, _) in bad.items()
        }
        for what, (code, stdout, stderr) in apc_push_many(ros_env, runs).items():
            assert code == EXIT_REFUSED, f"{what}: {stdout}{stderr}"
            assert bad[what][1] in stderr, f"{what}: {stderr}"
        overlap = apc_push(ros_env, "--link", "trunk", "--force", "1", "0", "0", "--duration", "1")
        assert overlap.returncode == EXIT_REFUSED and "overlap" in overlap.stderr, overlap.stderr
        delayed = apc_push(
            ros_env, "--link", "waist", "--force", "0", "1", "0", "--duration", "0.05",
            "--offset", "0", "0", "0.02", "--delay", "0.5",
        )  # fmt: skip
        assert delayed.returncode == EXIT_OK, delayed.stderr
        assert "steps [500, 550)" in delayed.stdout and "[0.0, 0.0, 0.02] m" in delayed.stdout
        assert sim.alive() and dist.alive()


def test_apc_push_without_a_disturbance_node_says_so(ros_env):
    out = apc_push(
        ros_env, "--link", "trunk", "--force", "2", "0", "0", "--duration", "0.1", "--timeout",
        "0.5",
    )  # fmt: skip
    assert out.returncode == EXIT_NO_NODE
    assert "no disturbance node found" in out.stderr


def test_apc_push_command_line():
    args = build_parser().parse_args(["--link", "waist", "--force", "0", "2", "0", "--duration",
                                      "0.125"])  # fmt: skip
    assert args.force == [0.0, 2.0, 0.0] and args.offset == [0.0, 0.0, 0.0]
    assert args.delay == 0.0 and args.timeout > 0.0
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(["--link", "trunk", "--force", "1", "0"])
    assert exc.value.code == 2
