"""Why the robot chooses what it does: the prediction-error monitor of the paper (goal switching, exploration
noise σ, valence; ``monitor``) and the rules that pick a goal and a command, the paper's and the field's
baselines (``selection``). Knows nothing of torch, mujoco or the world.

May import: common. (tests/test_layers.py checks it.)
"""
