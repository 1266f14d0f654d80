# Classical SMC, Eqs. (A.10) and (A.16): k0 and the Table A.1 uncertainty box (25 %).
# The nominal model (J0) comes from plant_nominal.yaml, lambda from sliding_surface.yaml.
/**:
  ros__parameters:
    gain_margin: 0.25             # k0 in (A.16), rad/s^2
    inertia_min: 0.15             # J_min, kg m^2 (Table A.1)
    inertia_max: 0.25             # J_max, kg m^2: +25 %, not printed in Table A.1 (see docs/model.md)
    stiction_torque_max: 2.7375   # Fs_max, N m
    coulomb_torque_max: 20.8625   # Fc_max, N m
    viscous_friction_max: 0.8125  # sigma_max, N m s/rad
    load_torque_max: 2.5          # T_L max, N m
