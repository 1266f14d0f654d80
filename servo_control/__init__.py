"""Sliding mode control laws for the servo actuator (pure Python) and their ROS 2 nodes."""
