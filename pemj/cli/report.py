"""``pemj report``: a grid's report, or several worlds' side by side."""

from __future__ import annotations

import argparse
import sys

from pemj.cli.registry import _command
from pemj.common.errors import PemjError


@_command("report")
def _cmd_report(args: argparse.Namespace) -> int:
    if args.worlds is None:
        if args.grid_dir is None:
            raise PemjError("pass GRID_DIR (a grid's report) or --worlds NAME=GRID_DIR NAME=GRID_DIR (two worlds)")
        if args.seeds is not None:
            raise PemjError("--seeds goes with --worlds; 'pemj report GRID_DIR' reports every finished seed")
        from pemj.presentation.report import build_report, verdict_summary

        beside = {}
        for item in args.beside or []:
            name, separator, folder = item.partition("=")
            if not separator or not name or not folder:
                raise PemjError(f"--beside takes NAME=GRID_DIR, e.g. v2=results/grid-v2, not {item!r}")
            beside[name] = folder
        path = build_report(args.grid_dir, progress=lambda line: print(f"pemj report: {line}", file=sys.stderr,
                                                                        flush=True), against=args.against,
                            beside=beside, experiments_only=args.experiments, out=args.out)
        for line in verdict_summary(path.parent):
            print(f"pemj report: {line}", file=sys.stderr)
        print(path)
        return 0
    if args.grid_dir is not None:
        raise PemjError("pass GRID_DIR or --worlds, not both")
    if args.against is not None or args.beside is not None:
        raise PemjError("--against and --beside go with GRID_DIR, not with --worlds")
    if args.out is None:
        raise PemjError("--worlds needs --out DIR, the folder the report goes to")
    from pemj.presentation.worlds_report import build_worlds_report

    print(build_worlds_report(args.worlds, args.out, args.experiments, args.seeds,
                              progress=lambda line: print(f"pemj report: {line}", file=sys.stderr, flush=True)))
    return 0
