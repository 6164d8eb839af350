"""Acceleration projection control (APC) on the ZMP-plane for a legged robot.

The core modules (model, zmp, polygon, projection, trajectory, controller, loop) import no ROS;
the ROS shell is `controller_node`, `bringup`.
"""

__version__ = "0.1.0"
