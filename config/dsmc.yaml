# Discrete-time SMC for the sampled loop (docs/discrete-time-control.md): one-step-delayed
# disturbance estimate (Su et al., 2000) and implicit switching (Acary and Brogliato, 2010).
# The nominal model (J0) comes from plant_nominal.yaml, lambda from sliding_surface.yaml.
/**:
  ros__parameters:
    switching_gain: 300.0     # K, rad/s^2: >= 2 (Fc_max + sigma_max 1 rad/s) / J_min = 289, so one
                              # sample absorbs a whole friction reversal (J0 K = 60 N m cap)
    reaching_factor: 0.0      # rho: s[k+1] = rho z[k]; 0 = deadbeat (Su et al.)
    estimator_gain: 1.0       # L: 1 = the raw one-step-delayed disturbance estimate
