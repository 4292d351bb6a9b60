"""What the robot learns: the convolutional autoencoder (``cae``), the forward and inverse models (``models``)
and their online training (``training``, with the compiled epoch in ``epoch``), the sample memory (``memory``)
and the goal SOM (``goals``). Knows nothing of mujoco.

May import: common. (tests/test_layers.py checks it.)
"""
