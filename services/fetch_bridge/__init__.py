"""Fetch bridge: the real Fetch over ROS 1, on the sim's Zenoh keys, with robot-side safety."""
