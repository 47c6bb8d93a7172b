"""Slow-subsystem (rigid) controllers and the ROS slow-controller node."""
