"""The one exception type that reaches the user as a one-line message.

Library code raises :class:`PemjError` for bad input (a wrong config key, a missing or
corrupt file, no GL backend, an impossible range). The CLI prints ``pemj: error: <message>``
and exits with :data:`EXIT_USAGE`; it never shows a traceback for these.
"""

EXIT_USAGE = 2
"""Exit status for bad input, as argparse uses for usage errors."""
EXIT_INTERRUPTED = 130
"""Exit status after Ctrl-C (SIGINT), 128 + 2 as shells report a process ended by it."""
EXIT_TERMINATED = 143
"""Exit status after SIGTERM (kill, timeout, Slurm, systemd), 128 + 15."""
EXIT_BROKEN_PIPE = 141
"""The exit status when stdout's reader went away (128 + SIGPIPE, as the shell reports a tool killed by it)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where pemj's own code can stop cleanly: a KeyboardInterrupt, so that every path that
    stops a run or a grid on Ctrl-C (the run marked interrupted and resumable, the grid's workers stopped)
    does the same for it. Its message, if any, names another cause of the same clean stop (a grid worker whose
    driver is gone, :data:`pemj.experiment.grid.runs.DRIVER_GONE`)."""


class PemjError(Exception):
    """A user-facing error: the message says what is wrong and how to fix it, on one line."""
