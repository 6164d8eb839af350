"""The machine a benchmark ran on: CPU, cores, load, library versions."""

from __future__ import annotations

import os
import platform
import sys
from importlib import metadata
from typing import Any


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def machine_info() -> dict[str, Any]:
    """CPU model, core count, load average (1, 5, 15 min) and the versions that matter."""
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = []
    try:
        with open("/proc/meminfo") as f:
            mem_kb = int(f.readline().split()[1])
    except (OSError, ValueError, IndexError):
        mem_kb = 0
    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "load_average": load,
        "memory_gb": round(mem_kb / 2**20, 1),
        "os": platform.platform(),
        "python": sys.version.split()[0],
        "rclpy": _version("rclpy"),
        "rmw": os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp (default)"),
        "pinocchio": _version("pin"),
        "pybullet": _version("pybullet"),
        "numpy": _version("numpy"),
        "cpuidle": _cpuidle(),
    }


def _cpuidle() -> str:
    """The cpuidle driver and governor ("haltpoll/haltpoll" in this VM), "" if none."""
    base = "/sys/devices/system/cpu/cpuidle"
    try:
        with open(f"{base}/current_driver") as d, open(f"{base}/current_governor_ro") as g:
            return f"{d.read().strip()}/{g.read().strip()}"
    except OSError:
        return ""


def describe(info: dict[str, Any]) -> str:
    """One paragraph for the console."""
    load = ", ".join(str(x) for x in info["load_average"])
    return (
        f"{info['cpu']}, {info['cores']} cores, {info['memory_gb']} GB, load average {load}; "
        f"{info['os']}; Python {info['python']}, rclpy {info['rclpy']} ({info['rmw']}), "
        f"pinocchio {info['pinocchio']}, pybullet {info['pybullet']}, numpy {info['numpy']}"
    )
