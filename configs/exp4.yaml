# Experiment 4 of the paper's table (AC §9): moving goals, adaptive noise, greedy random commands 3 %.
# Overrides only; every other value is the documented default in pemj/common/config.py.
# 5000 iterations (paper §3) is the default run.iterations.
# goals.fixed stays false: the goal SOM learns online from observed codes (moving goals).
# monitor.fixed_noise stays false: sigma follows the MSE slope (adaptive noise).
run:
  greedy_probability: 0.03   # 3 % uniform random motor commands (the greedy strategy)
