"""The simulated robot: a PyBullet simulator core (no ROS) and its ROS nodes."""
