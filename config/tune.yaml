# Robust tuning (servo-sil tune): the law's gains that minimise the worst max|e1| over plants drawn
# from the Table A.1 box, subject to limits on every plant. Not the paper's constants: the tuned
# gains go to a separate parameter file (e.g. runs/tune/dsmc_tuned.yaml), never into config/.
/**:
  ros__parameters:
    samples: 1000               # N, plants of the tuning draw
    seed: 6                     # seed of the tuning draw (the sweep's: the same 1,000 plants)
    check_samples: 1000         # plants of the fresh draw the result is judged on as well
    check_seed: 7               # a different seed: plants the optimiser never saw
    rms_torque_limit: 25.0      # N m, on every plant (today's DSMC worst case over the box)
    torque_variation_limit: 2000.0  # N m/s, on every plant (SMC: 8e4; the paper's DSMC: 815 nominal)
    iterations: 30              # generations of differential evolution
    population: 6               # candidates per generation = population x number of gains
    optimiser_seed: 1           # seed of the optimiser: the same seed gives the same result
    margin: 0.05                # the search keeps every limit 5 % tighter, for plants it never saw
    tolerance: 0.002            # a smaller gain of the best score (log10 rad, 0.5 %) is no improvement
    patience: 6                 # stop after this many generations without improvement
    # Search box of each law's gains: [low, high]; searched on a log scale where high/low >= 10.
    # lambda stops at 1/Ts = 1000 1/s: beyond lambda Ts = 1 the sampled surface is no longer the
    # continuous one (e1 decays by 1 - lambda Ts per sample on it).
    search_box:
      smc:
        surface_slope: [2.0, 1000.0]
        gain_margin: [0.01, 100.0]
      asmc:
        surface_slope: [2.0, 1000.0]
        band_width: [0.003, 3.0]
        initial_gain: [1.0, 200.0]
        gain_rate: [100.0, 100000.0]
        gain_floor: [0.5, 100.0]
        filter_time_constant: [0.0001, 0.05]
        sample_aware_band: [0.0, 3.0]
      dsmc:
        surface_slope: [5.0, 1000.0]
        switching_gain: [50.0, 3000.0]
        reaching_factor: [0.0, 0.9]
        estimator_gain: [0.2, 1.0]
