"""``pemj bench``: the benchmarks."""

from __future__ import annotations

import argparse

from pemj.cli.arguments import _shortcut_sets
from pemj.cli.registry import _command
from pemj.common.errors import PemjError


@_command("bench")
def _cmd_bench(args: argparse.Namespace) -> int:
    import importlib

    args.sets = [*args.sets, *_shortcut_sets(args)]
    if args.repeats < 1:
        raise PemjError(f"--repeats must be at least 1, not {args.repeats}")
    if args.iterations is not None and args.part != "loop":
        raise PemjError(f"--iterations is for 'bench loop', not 'bench {args.part}'")
    if args.iterations is not None and args.iterations < 1:
        raise PemjError(f"--iterations must be at least 1, not {args.iterations}")
    name = f"pemj.bench.{args.part}"
    try:
        module = importlib.import_module(name)
    except ModuleNotFoundError as error:
        if error.name != name:
            raise
        raise PemjError(f"benchmark '{args.part}' is not part of this pemj yet ({name} is missing)") from None
    return module.main(args)
