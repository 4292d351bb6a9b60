"""The pemj command line: run, plot, grid, report, verify, dataset, train-cae, diagnose, config, numerics, bench.

One module per sub-command (``pemj/cli/run.py`` for ``pemj run``, ...), each a small handler that turns arguments
into library calls; ``arguments`` builds the parser, ``plan`` the text a run prints before it starts, ``progress``
what long work shows while it goes (also for :func:`pemj.api.run_grid`), and ``main`` the entry point. Bad input
raises :class:`~pemj.common.errors.PemjError`; :func:`main` prints it as one line, exits 2, and never shows a
traceback for it.
"""

from pemj.cli.main import main, run_console

__all__ = ["main", "run_console"]
