# Experiment 2 of the paper's table (AC §9): moving goals, fixed noise, greedy random commands 0 %.
# Overrides only; every other value is the documented default in pemj/common/config.py.
# 5000 iterations (paper §3) is the default run.iterations.
# goals.fixed stays false: the goal SOM learns online from observed codes (moving goals).
monitor:
  fixed_noise: true      # sigma held at monitor.fixed_sigma = 0.05 instead of following the MSE slope
# run.greedy_probability stays 0: no greedy random commands.
