"""The package's Fast DDS profile (msg_tools.dds): named for every node, honoured by Fast DDS."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from apc_controller.bringup import child_env
from msg_tools.dds import PROFILE_FILE, PROFILE_VARIABLE, use_package_profile

# A node process as the package starts one: the profile named by init_node_process, then a
# participant and a reliable writer (which is what the profile configures).
NODE = """
import sys
from msg_tools.ros_params import init_node_process
import rclpy
from std_msgs.msg import String
assert init_node_process("probe", None) == 0
node = rclpy.create_node("dds_profile_probe")
node.create_publisher(String, "/dds_profile_probe", 10)
import os
print(os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"])
node.destroy_node()
rclpy.shutdown()
"""


def test_the_package_profile_is_named_unless_the_environment_names_one() -> None:
    env: dict[str, str] = {}
    assert use_package_profile(env) == str(PROFILE_FILE)
    assert env[PROFILE_VARIABLE] == str(PROFILE_FILE)
    mine = {PROFILE_VARIABLE: "/etc/my_fastdds.xml"}
    assert use_package_profile(mine) == "/etc/my_fastdds.xml"
    assert child_env(42)[PROFILE_VARIABLE]  # every child of apc_bringup has one


def _run_node(env: dict[str, str]) -> tuple[int, str, str]:
    """(exit code, the profile file the node named, all it printed: Fast DDS logs to stdout)."""
    done = subprocess.run([sys.executable, "-c", NODE], env=env, capture_output=True,
                          text=True, timeout=60)
    lines = done.stdout.strip().splitlines()
    return done.returncode, lines[-1] if lines else "", done.stdout + done.stderr


@pytest.mark.ros
def test_fast_dds_parses_the_package_profile(ros_env: dict[str, str], tmp_path: Path) -> None:
    """A node process loads the shipped file with no XML error; the same node given a profile
    with one wrong tag reports Fast DDS's parser error (what the first check would see)."""
    env = {k: v for k, v in ros_env.items() if k != PROFILE_VARIABLE}
    code, named, output = _run_node(env)
    assert code == 0, output
    assert named == str(PROFILE_FILE)
    assert "XMLPARSER" not in output, output

    broken = tmp_path / "broken.xml"
    broken.write_text(PROFILE_FILE.read_text().replace("heartbeatPeriod", "heartbeatPeriodX"))
    code, named, output = _run_node({**env, PROFILE_VARIABLE: str(broken)})
    assert named == str(broken)
    assert "XMLPARSER" in output and "heartbeatPeriodX" in output, output
