"""One run and many: a run's inputs prepared once (``preparation``), the loop of the paper's experiments
(``loop``), the run folder (``runlog``), the competence evaluation (``competence``), grids of runs (``grid``),
replays and re-verification (``replay``, ``verify``), a world's learnability (``diagnose``) and TensorBoard
events (``tensorboard``). Joins the world, the learners and the motivation; draws nothing.

May import: common, world, learning, motivation. (tests/test_layers.py checks it.)
"""
