# What the paper claims (Sec. 5), and the windows our metrics use to check the claims.
/**:
  ros__parameters:
    metrics_start: 0.5              # s: steady-state metrics are taken over t >= this
    settling_time: 0.5              # s: "time to reach the desired angle and velocity < 0.5 s"
    position_error_bound: 0.00025   # rad: "max position error does not exceed 2.5e-4 rad"
    band_entry_time: 0.007          # s: "|s| does not exceed eps after 7e-3 s"
    effort_reduction_nominal: 0.35  # ASMC effort 35 % below SMC, nominal parameters
    effort_reduction_perturbed: 0.32  # 32 % below, +15 % parameters and T_L = 2.5 N m
