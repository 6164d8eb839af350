"""ament_python / pip packaging for apc_controller (three Python packages, one ROS package)."""

from glob import glob

from setuptools import find_packages, setup

package_name = "apc_controller"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "benchmarks", "benchmarks.*"]),
    package_data={"msg_tools": ["fastdds_profile.xml"]},  # the nodes' Fast DDS profile
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/urdf", glob("urdf/*.urdf")),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
    ],
    python_requires=">=3.10",
    # What the nodes and tools import at run time; a ROS install brings rclpy and the messages.
    install_requires=[
        "setuptools",
        "numpy",
        "pyyaml",
        "pybullet",  # the simulator
        "pin",  # Pinocchio: the controller's model
        "mcap",  # bags: written and read
        "rosbags",  # bags: types, metadata, other storage
        "matplotlib",  # the report's figures
    ],
    extras_require={
        # A pip-only machine: rclpy and the messages as wheels (ROS 2 Jazzy from PyPI).
        "ros": ["ros-jazzy-rclpy[fastrtps]", "ros-jazzy-common-interfaces"],
        # apc.method: qp (imported only then; without it that method says to install it).
        "qp": ["daqp"],
        # apc_sweep's engine (imported only by apc_sweep): a robot that only runs the nodes does
        # not need a cluster scheduler.
        "sweep": ["dask[distributed]"],
        # The optimal push bound (apc_controller.optimal_bound, apc_sweep --optimal): crocoddyl's
        # PyPI wheels (3.2.1) are built against Pinocchio 4.0.0; with 4.1.0 its contact
        # dynamics crash (segmentation fault, measured), so this extra holds Pinocchio at 4.0.0.
        "optimal": ["crocoddyl==3.2.1", "mim-solvers==0.3.0", "pin==4.0.0", "libpinocchio==4.0.0"],
        "sim": ["daqp", "dask[distributed]"],  # the former name (the rest is required now)
        "test": ["pytest", "hypothesis", "ruff", "daqp", "mcap-ros2-support", "dask[distributed]"],
    },
    zip_safe=True,
    maintainer="apc_controller developers",
    maintainer_email="dev@apc.local",
    description="Acceleration projection control (APC) on the ZMP-plane for a legged robot.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "apc_sim = sim_bridge.sim_node:main",
            "apc_controller = apc_controller.controller_node:main",
            "apc_disturbance = sim_bridge.disturbance_node:main",
            "apc_record = msg_tools.recorder:main",
            "apc_push = sim_bridge.push_cli:main",
            "apc_report = apc_controller.report.cli:main",
            "apc_bringup = apc_controller.bringup:main",
            "apc_sweep = apc_controller.sweep.cli:main",
        ],
    },
)
