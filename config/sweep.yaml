# Robustness sweep (servo-sil sweep): plants drawn uniformly over the Table A.1 box around Table 1.
/**:
  ros__parameters:
    samples: 1000         # N, plants drawn per sweep
    seed: 6               # seed of numpy's default_rng: the same seed draws the same plants
    spread: 0.25          # every parameter within +-25 % of nominal (Table A.1: 25 % uncertainty)
    late_fraction: 0.0    # probability per tick that the plant applies the previous command (late)
    chunk: 4096           # plants run at once: bounds the working memory of a sweep, whatever N
