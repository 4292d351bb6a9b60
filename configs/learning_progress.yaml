# Baseline: learning-progress goal selection (issue 26; docs/baselines.md), explauto's discretised progress
# interest model with one cell per goal: each goal's competence progress |cov(t, c)|, c = -error / (the run's
# first goal error), over its last
# selection.progress_window = 15 goal errors (explauto "low_card": 15), a goal drawn with probability
# exp(6 * progress) (explauto "low_card" temperature 6), or a uniform goal with probability 0.1
# (Laversanne-Finot, Pere & Oudeyer 2018: eps_random 0.1), at each switch every 51 iterations (the paper's
# dwell; explauto chooses at every iteration). The rest is exp7 (fixed goals, fixed noise, 3 % random commands).
# Overrides only; every other value is the documented default in pemj/common/config.py.
goals:
  fixed: true
monitor:
  fixed_noise: true           # sigma held at monitor.fixed_sigma = 0.05
selection:
  goal_rule: learning_progress
  # progress_window: 15, progress_temperature: 6.0, progress_epsilon: 0.1 are the defaults
run:
  greedy_probability: 0.03
