# Baseline: random motor babbling (issue 26; docs/baselines.md). Every command uniform in [0, 1]^2; no goal
# is pursued and no monitor is in control. The memory, the training, the world, the CAE, the models and the
# test set are the paper's (exp7's settings below, though no goal or noise is read).
# Overrides only; every other value is the documented default in pemj/common/config.py.
goals:
  fixed: true                 # as the goal baselines (the goal SOM is trained but never used here)
monitor:
  fixed_noise: true           # as the goal baselines (no noise is added to a uniform command)
selection:
  command_rule: random_motor  # every command uniform; goal, goal_error and intended are left empty
run:
  greedy_probability: 0.03    # as exp7; every command is uniform anyway
