"""Quintic joint-space reference trajectories and the ROS trajectory node."""
