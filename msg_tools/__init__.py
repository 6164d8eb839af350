"""ROS message <-> numpy conversions (in pairs), bag writing and the recorder."""
