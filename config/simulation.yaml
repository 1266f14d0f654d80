# Simulation and actuator settings shared by the offline runner and the node graph.
/**:
  ros__parameters:
    control_period: 0.001         # Ts, s: controller sample period (1 kHz, the node graph's rate)
    substep: 0.001                # h, s: fixed RK4 step of the plant, Ts / h must be an integer
    paper_step: 0.00001           # s: the fine step used for the paper comparison (Ts = h)
    duration: 2.0                 # s
    initial_position_error: 0.0008726646259971648   # e1(0) = pi / 3600, rad
    initial_velocity_error: 0.0   # e2(0), rad/s
    max_torque: 200.0             # N m: actuator limit, commands beyond it are clamped
    command_timeout: 0.05         # s: no fresh command for this long -> zero torque
