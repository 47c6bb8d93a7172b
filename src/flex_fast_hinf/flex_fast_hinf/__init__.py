"""Fast-subsystem H-infinity/LQR design, controllers and ROS node."""
