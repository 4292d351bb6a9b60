"""The entry point: parse, call the sub-command's handler, and turn every expected failure into one line
and an exit status."""

from __future__ import annotations

import errno
import os
import sys
from pathlib import Path
from typing import Sequence

from pemj.cli import (bench, config, dataset, diagnose, grid, numerics, plot, report, run,  # noqa: F401
                      train_cae, verify)  # each registers its sub-command's handler
from pemj.cli.arguments import _parser
from pemj.cli.registry import _HANDLERS
from pemj.common.errors import EXIT_BROKEN_PIPE, EXIT_INTERRUPTED, EXIT_TERMINATED, EXIT_USAGE, PemjError, Terminated

_WRITE_ERRORS = {errno.ENOSPC, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS}
"""OS errors of a write that the machine, not pemj, refused: one line each (:func:`_write_error`)."""


def _write_error(error: OSError) -> str:
    """One line for a refused write: the file, why, and for a full disk the file system that is full and its free
    space (a full disk often leaves a few MB, reserved for root or below a block). A run's files
    are written atomically, so what was written before stays whole and a run resumes from its checkpoint."""
    import shutil

    from pemj.common.files import mount_point

    name = Path(error.filename) if error.filename else None
    where = f"{name}" if name else "a file"
    if error.errno in (errno.ENOSPC, errno.EDQUOT):
        full = "the file system" if name is None else f"the file system at {mount_point(name)}"
        free = f", {shutil.disk_usage(mount_point(name)).free / 1e6:,.1f} MB free" if name is not None else ""
        return (f"no space left to write {where} ({full} is full{free}); free some space there and run the same "
                "command again (a run continues with 'pemj run --resume RUN_DIR'; nothing written is lost)")
    return f"cannot write {where} ({error.strerror}); make it writable or choose another folder"


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> str:
    """How the command line shows a warning: one line, ``pemj: warning: …`` (no source line)."""
    return f"pemj: warning: {message}\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    import warnings

    warnings.formatwarning = _one_line_warning
    args = _parser().parse_args(argv)
    try:
        return _HANDLERS[args.command](args)
    except PemjError as error:
        print(f"pemj: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as error:
        if error.errno not in _WRITE_ERRORS:
            raise
        print(f"pemj: error: {_write_error(error)}", file=sys.stderr)
        return EXIT_USAGE
    except Terminated as stop:
        print(f"pemj: {str(stop) or 'terminated (SIGTERM)'}", file=sys.stderr)
        return EXIT_TERMINATED
    except KeyboardInterrupt as stop:
        print(f"pemj: {str(stop) or 'interrupted'}", file=sys.stderr)
        return EXIT_INTERRUPTED


def run_console() -> None:
    """The ``pemj`` console script and ``python -m pemj``: exit with :func:`main`'s status.

    After an interrupt that :func:`main` handled, the process ends at once with
    :data:`EXIT_INTERRUPTED` (the output flushed, the run's files already closed): CPython would
    otherwise end it by SIGINT instead whenever the KeyboardInterrupt had passed through an ``exec``
    of a string (a lazy import that builds a dataclass does one), whose flag for an unhandled
    interrupt outlives the handling.

    Output into a pipe whose reader has gone (``pemj numerics | head -1``) ends the command quietly with
    :data:`~pemj.common.errors.EXIT_BROKEN_PIPE`, as a shell's own tools do, instead of a traceback.

    A crash in C code (MuJoCo, Mesa, BLAS, numba) prints every thread's Python stack on stderr (faulthandler)
    instead of a bare "Segmentation fault", so that it says where it happened.
    """
    import faulthandler

    faulthandler.enable(all_threads=True)
    try:
        status = main()
    except BrokenPipeError:  # the reader went away (pemj … | head): stop quietly, as other Unix tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        raise SystemExit(EXIT_BROKEN_PIPE) from None
    if status in (EXIT_INTERRUPTED, EXIT_TERMINATED):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    raise SystemExit(status)


if __name__ == "__main__":
    run_console()
