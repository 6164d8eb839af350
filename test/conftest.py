"""Test-wide environment: DDS stays on this host, each ROS test gets its own domain.

Set before anything imports rclpy, whatever the caller's environment says.
"""

from __future__ import annotations

import itertools
import os
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import settings

REPO = Path(__file__).resolve().parents[1]

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_DOMAIN_ID"] = "59"  # in-process default; tests that start processes pick their own
os.environ["ROS_LOG_DIR"] = tempfile.mkdtemp(prefix="apc_ros_log_")
os.environ["AMENT_PREFIX_PATH"] = sys.prefix
os.environ.setdefault("MPLBACKEND", "Agg")

# Property tests draw the same examples on every run (`make test` passes or fails the same way
# each time: a failure is reproducible, not a lottery); `--hypothesis-profile=explore` draws new
# ones, to hunt for cases (a case found that way becomes a fix or an @example).
settings.register_profile("repeatable", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile("repeatable")

# Domains 60..101 cycle through the tests of one run (ids above 101 fail: ports too high). The
# cycle starts at an offset from the PID so that two test runs on one machine rarely collide;
# APC_TEST_DOMAINS=LOW-HIGH gives a run a range of its own (two suites at once on one machine).
_low, _, _high = os.environ.get("APC_TEST_DOMAINS", "60-101").partition("-")
_lo, _hi = int(_low), int(_high)
_first = _lo + os.getpid() % (_hi - _lo + 1)
_domains = itertools.cycle([*range(_first, _hi + 1), *range(_lo, _first)])


@pytest.fixture
def domain_id() -> int:
    """A private ROS_DOMAIN_ID for one test."""
    return next(_domains)


@pytest.fixture
def ros_env(domain_id: int, tmp_path: Path) -> dict[str, str]:
    """Environment for child processes of one test: localhost-only DDS on a private domain."""
    env = os.environ.copy()
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_LOG_DIR"] = str(tmp_path / "ros_log")
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONFAULTHANDLER"] = "1"  # a native crash leaves the Python stacks in the node's log
    return env
