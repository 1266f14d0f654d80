# Table 2 of the paper: every parameter 1.15 x nominal, load torque T_L = 2.5 N m.
/**:
  ros__parameters:
    inertia: 0.23             # J, kg m^2
    stiction_torque: 2.5185   # Fs, N m
    coulomb_torque: 19.1935   # Fc, N m
    stribeck_velocity: 0.0115 # x_s', rad/s
    viscous_friction: 0.7475  # sigma, N m s/rad
    load_torque: 2.5          # T_L, N m
