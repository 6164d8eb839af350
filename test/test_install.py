"""``pip install .[ros]`` into a clean venv (the pip-only machine: ``ros`` only adds rclpy and the
messages) gives working executables: every console script loads, ``apc_report`` makes a report,
and the one optional dependency (DAQP, for ``apc.method: qp``) missing is one line naming it.

About 50 s with a warm pip cache (it downloads the wheels from PyPI on a fresh machine).
"""

from __future__ import annotations

import os
import subprocess
import venv
from pathlib import Path

import pytest
from report_bags import write_bag

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.ros

LOAD_EVERY_SCRIPT = """
from importlib.metadata import distribution
eps = [e for e in distribution('apc_controller').entry_points if e.group == 'console_scripts']
for e in eps:
    assert callable(e.load()), e
print(sorted(e.name for e in eps))
"""


def test_pip_install_gives_working_tools(tmp_path, ros_env):
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True, clear=True).create(env_dir)
    py, bin_dir = env_dir / "bin" / "python", env_dir / "bin"
    env = {k: v for k, v in ros_env.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env["AMENT_PREFIX_PATH"] = str(env_dir)
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    # --no-compile: the byte-code of every dependency is not what this test is about (24-26 s
    # against 30-36 s for the install here).
    install = subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--no-compile",
                              f"{REPO}[ros]"],
                             env=env, capture_output=True, text=True, timeout=600)  # fmt: skip
    assert install.returncode == 0, install.stdout[-3000:] + install.stderr[-3000:]

    loaded = subprocess.run([str(py), "-c", LOAD_EVERY_SCRIPT], env=env, cwd=tmp_path,
                            capture_output=True, text=True, timeout=120)  # fmt: skip
    assert loaded.returncode == 0, loaded.stderr
    for name in ("apc_sim", "apc_controller", "apc_disturbance", "apc_record", "apc_report",
                 "apc_bringup", "apc_push", "apc_sweep"):  # fmt: skip
        assert name in loaded.stdout and (bin_dir / name).is_file(), name

    # the installed package, not this tree: run from elsewhere, on a bag of this test
    write_bag(tmp_path / "bag", last=299)
    made = subprocess.run([str(bin_dir / "apc_report"), str(tmp_path / "bag"), "-o",
                           str(tmp_path / "out")], env=env, cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert made.returncode == 0, made.stdout + made.stderr
    assert (tmp_path / "out" / "report.html").is_file()
    where = subprocess.run([str(py), "-c", "import apc_controller; print(apc_controller.__file__)"],
                           env=env, cwd=tmp_path, capture_output=True, text=True)  # fmt: skip
    assert str(env_dir) in where.stdout
    # the nodes' Fast DDS profile is installed with the package (package data)
    profile = subprocess.run([str(py), "-c", "from msg_tools.dds import PROFILE_FILE as f;"
                              "print(f, f.is_file())"], env=env, cwd=tmp_path,
                             capture_output=True, text=True)  # fmt: skip
    assert str(env_dir) in profile.stdout and profile.stdout.split()[-1] == "True", profile

    # DAQP is not installed: the qp method says so in one line, exit 2, the others work
    assert subprocess.run([str(py), "-c", "import daqp"], env=env,
                          capture_output=True).returncode != 0  # fmt: skip
    qp = subprocess.run([str(bin_dir / "apc_controller"), "--ros-args", "-p", "apc.method:=qp"],
                        env=env, cwd=tmp_path, capture_output=True, text=True,
                        timeout=60)  # fmt: skip
    lines = qp.stderr.strip().splitlines()
    assert qp.returncode == 2, qp.stderr
    assert len(lines) == 1 and "pip install daqp" in lines[0], qp.stderr
    offline = subprocess.run(
        [str(py), "-c", "from apc_controller.controller import ApcController;"
         "from apc_controller.controller_config import ControllerConfig;"
         "ApcController(ControllerConfig()); print('default method ok')"],
        env=env, cwd=tmp_path, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert "default method ok" in offline.stdout, offline.stderr
