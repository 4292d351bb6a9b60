"""The benchmarks of ``pemj bench``: the world's rendering and stepping (``world``), learning (``learning``),
one loop iteration (``loop``) and where a run's time goes (``costs``). Medians, with the machine.

May import: every layer. (tests/test_layers.py checks it.)
"""
