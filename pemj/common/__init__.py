"""What every layer shares and nothing else: the configuration (``config``), one-line errors (``errors``), the
seeds (``seeding``), the cache folder (``cache``), atomic files and folder swaps (``files``), the portable
numerics (``numerics``) and the measured speeds the plans quote (``speed_figures``). Imports no other layer,
and neither torch nor mujoco.

May import: nothing of pemj's. (tests/test_layers.py checks it.)
"""
