"""Servo actuator model, reference, offline closed-loop simulation and metrics (pure Python),
and the simulator and reference ROS 2 nodes (``servo_sim.nodes``)."""
