# Baseline: curiosity by prediction error (issue 26; docs/baselines.md): at each switch, every 51 iterations
# (the paper's dwell), the goal whose current goal error |g - F(I(g))| is largest, measured on every goal with
# the models as they are. The rest is exp7 (fixed goals, fixed noise, 3 % random commands).
# Overrides only; every other value is the documented default in pemj/common/config.py.
goals:
  fixed: true
monitor:
  fixed_noise: true           # sigma held at monitor.fixed_sigma = 0.05
selection:
  goal_rule: prediction_error
run:
  greedy_probability: 0.03
