# Table 1 of the paper: DC servo actuator and friction model, nominal parameters (Xie, 2007).
/**:
  ros__parameters:
    inertia: 0.2              # J0, kg m^2
    stiction_torque: 2.19     # Fs0, N m
    coulomb_torque: 16.69     # Fc0, N m
    stribeck_velocity: 0.01   # x_s', rad/s
    viscous_friction: 0.65    # sigma0, N m s/rad
    load_torque: 2.0          # T_L0, N m
