"""node_main's clean-up: a half-built node is destroyed at once, a stuck teardown is bounded.

The Fast DDS deadlock the bound is for (a participant's destruction spinning in
``DomainParticipant::set_listener`` while a discovery callback is blocked) cannot be caused on
demand; what is checked is that a process whose clean-up does not end exits, with its code and
one line saying why, and that a node refused in its ``__init__`` is destroyed by `construct`
before the error goes on.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest

pytestmark = pytest.mark.ros


def test_a_clean_up_that_does_not_end_exits_with_its_code_and_says_why():
    script = textwrap.dedent("""
        import time
        from msg_tools.spin import exit_if_stuck
        exit_if_stuck("stuck_node", 3, 0.5)
        time.sleep(60)  # a teardown that never returns
    """)
    start = time.monotonic()
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=30)
    took = time.monotonic() - start
    assert done.returncode == 3, done.stderr
    assert 0.5 <= took < 20.0, took
    assert done.stderr.strip().startswith("stuck_node: the middleware's clean-up did not end "
                                          "within 0.5 s"), done.stderr


def test_a_clean_up_stuck_in_a_call_that_keeps_the_gil_still_exits_with_its_code():
    # rclpy's calls into rcl keep the GIL: a participant's destruction that never returns
    # stops every Python thread, the Python timer of exit_if_stuck with them.
    script = textwrap.dedent("""
        import ctypes
        from msg_tools.spin import exit_if_stuck
        exit_if_stuck("stuck_node", 3, 0.5)
        ctypes.PyDLL(None).sleep(60)  # a C call that keeps the GIL and does not return
        print("the call returned")
    """)
    start = time.monotonic()
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=30)
    took = time.monotonic() - start
    assert done.returncode == 3, done.stderr
    assert took < 20.0, took
    assert "the call returned" not in done.stdout


def test_a_refused_node_whose_destruction_hangs_says_why_and_exits_2(ros_env):
    script = textwrap.dedent("""
        import ctypes
        import sys
        from rclpy.node import Node
        import msg_tools.spin as spin

        spin.TEARDOWN_LIMIT_S = 0.5

        class Refused(Node):
            def __init__(self):
                super().__init__("refused_hanging")
                raise ValueError("max_force=-1 is below its bound 0")

            def destroy_node(self):
                ctypes.PyDLL(None).sleep(60)  # the Fast DDS hang: never returns, GIL kept

        sys.exit(spin.node_main("refused_hanging", lambda: "", Refused, [],
                                config_errors=(ValueError,)))
    """)
    start = time.monotonic()
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60, env=ros_env)
    took = time.monotonic() - start
    assert done.returncode == 2, done.stderr[-2000:]
    assert took < 30.0, took
    assert ("refused_hanging: invalid parameters: max_force=-1 is below its bound 0"
            in done.stderr), done.stderr


def test_a_node_refused_in_its_init_is_destroyed_before_the_error_goes_on(ros_env):
    script = textwrap.dedent("""
        import rclpy
        from rclpy.node import Node
        from msg_tools.spin import construct

        built = []

        class Refused(Node):
            def __init__(self):
                super().__init__("refused")
                self.create_publisher(__import__("std_msgs.msg").msg.String, "/refused", 1)
                built.append(self)
                raise ValueError("bad parameter")

        rclpy.init()
        try:
            construct(Refused, "refused")
        except ValueError as exc:
            print("raised:", exc)
        node = built[0]
        print("publishers left:", len(list(node.publishers)))
        try:
            with node.handle:
                pass
            print("handle: alive")
        except Exception as exc:
            print("handle:", type(exc).__name__)
        rclpy.shutdown()
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60, env=ros_env)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.splitlines()
    assert "raised: bad parameter" in lines, done.stdout
    assert "publishers left: 0" in lines, done.stdout
    assert "handle: InvalidHandle" in lines, done.stdout
