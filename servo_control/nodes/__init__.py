"""ROS 2 controller nodes: one executable per control law, all built on ControllerNode."""
