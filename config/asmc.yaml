# Adaptive SMC, Eqs. (6)-(10), constants of Sec. 5.
/**:
  ros__parameters:
    band_width: 0.03              # epsilon, rad/s
    initial_gain: 16.0            # K(0), N m
    gain_rate: 9300.0             # alpha, N m / rad  (dK/dt = alpha * abs(s))
    gain_floor: 5.0               # gamma, N m
    filter_time_constant: 0.001   # tau, s
    sample_aware_band: 0.0        # c: 0 = the paper's eps; else eps_eff = max(eps, c K Ts / J0)
