# Baseline: random goal babbling (issue 26; docs/baselines.md): a goal drawn uniformly from the goal SOM's
# goals at each switch, held for monitor.min_dwell + 1 = 51 iterations (the paper's dwell), I(goal) plus
# fixed noise, no prediction-error dynamics. The rest is exp7 (fixed goals, fixed noise, 3 % random
# commands), so this and exp7 differ only in how a goal is chosen.
# Overrides only; every other value is the documented default in pemj/common/config.py.
goals:
  fixed: true                 # a goal space given in advance, as the field's goal babblers have it
monitor:
  fixed_noise: true           # sigma held at monitor.fixed_sigma = 0.05
selection:
  goal_rule: random
run:
  greedy_probability: 0.03    # 3 % uniform random motor commands, as exp7
