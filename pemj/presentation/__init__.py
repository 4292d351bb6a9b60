"""What a person reads: figures of a run, a CAE and a diagnosis (``plots``, ``cae_plots``,
``diagnose_plots``), the reports over grids and worlds (``report``, ``worlds_report``, ``competence_report``),
and the statistics every report uses (``statistics``).

May import: common, world, learning, motivation, experiment. (tests/test_layers.py checks it.)
"""
