"""Flexible two-link arm plant model, simulator and ROS plant node."""
