"""ROS 2 nodes of the simulator side: the plant and the reference (thin shells over the core)."""
