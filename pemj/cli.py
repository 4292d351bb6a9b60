"""The ``pemj`` command line: ``run | dataset | train-cae | plot | bench | grid | report``.

Each sub-command is one small handler that turns arguments into library calls. Bad input
raises :class:`~pemj.errors.PemjError`; :func:`main` prints it as one line, exits 2, and never
shows a traceback for it.
"""

from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence

from pemj.errors import EXIT_USAGE, PemjError

Handler = Callable[[argparse.Namespace], int]
_HANDLERS: dict[str, Handler] = {}


def _command(name: str) -> Callable[[Handler], Handler]:
    """Register ``function`` as the handler of sub-command ``name``."""

    def register(function: Handler) -> Handler:
        _HANDLERS[name] = function
        return function

    return register


def _add_config_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", action="append", default=[], metavar="YAML",
                        help="override file(s), applied in order over the defaults")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="sets",
                        help="one override, e.g. --set goals.fixed=true (value parsed as YAML)")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pemj", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    dataset = sub.add_parser("dataset", help="regenerate the synthetic visuo-motor dataset (raster scan)")
    _add_config_arguments(dataset)
    dataset.add_argument("--out", metavar="FILE", help="dataset file to write (default: the cache)")
    dataset.add_argument("--jpeg-folder", metavar="DIR",
                         help="also write the frames in the authors' x{XXX}_y{YYY}.jpeg layout")
    dataset.add_argument("--contact-sheet", metavar="PNG", help="where to write the contact sheet")
    dataset.add_argument("--force", action="store_true", help="rescan even if the file exists")

    bench = sub.add_parser("bench", help="benchmarks: rendering, physics, scan, learning, loop")
    _add_config_arguments(bench)
    bench.add_argument("part", nargs="?", default="world", choices=("world", "learning", "loop"),
                       help="which benchmark (default: world)")
    bench.add_argument("--repeats", type=int, default=5, help="repetitions; medians are reported")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        return _HANDLERS[args.command](args)
    except PemjError as error:
        print(f"pemj: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("pemj: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
