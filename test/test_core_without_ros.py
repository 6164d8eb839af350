"""The functional core imports and runs without ROS: no rclpy anywhere in its import graph."""

import subprocess
import sys

CORE_MODULES = [
    "msg_tools.errors",
    "msg_tools.paths",
    "apc_controller.model",
    "apc_controller.zmp",
    "apc_controller.polygon",
    "apc_controller.projection",
    "apc_controller.trajectory",
    "apc_controller.controller",
    "apc_controller.controller_config",
    "apc_controller.controller_params",
    "apc_controller.scenario",
    "apc_controller.loop",
    "apc_controller.optimal_bound",
    "apc_controller.report",
    "sim_bridge.push",
    "sim_bridge.simulator",
    "sim_bridge.sim_settings",
    "msg_tools.bag",
    "msg_tools.bag.repair",
    "msg_tools.params",
    "msg_tools.dds",
    "msg_tools.recorder_counts",
]

SCRIPT = f"""
import importlib, sys
for name in {CORE_MODULES!r}:
    importlib.import_module(name)
from sim_bridge.simulator import Simulator
from apc_controller.controller import ApcController, RobotState
from apc_controller.controller_config import ControllerConfig
from apc_controller.controller_params import config_from_params, config_to_params
sim = Simulator()
ctrl = ApcController(config_from_params(config_to_params(ControllerConfig())))
obs = sim.reset()
for _ in range(20):
    cmd = ctrl.step(RobotState(time=obs.time, q=obs.q, v=obs.v, foot_wrench=obs.foot_wrench))
    obs = sim.step(cmd.tau)
sim.close()
leaked = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_runtime_py'))
print('LEAKED', leaked)
assert 'rclpy' not in sys.modules, leaked
"""


def test_core_runs_headless_without_rclpy():
    # A fresh interpreter: this test process may already have rclpy loaded by other tests.
    result = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "LEAKED []" in result.stdout
