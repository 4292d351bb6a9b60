"""``pemj plot``: the figures of a run folder."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pemj.cli.registry import _command


@_command("plot")
def _cmd_plot(args: argparse.Namespace) -> int:
    from pemj.experiment.runlog import RunLog
    from pemj.presentation.plots import plot_run

    state = RunLog(args.run_dir).state()
    from pemj.common.files import check_can_create

    check_can_create(Path(args.run_dir) / "figures", "the figures' folder")
    for path in plot_run(args.run_dir):
        print(path)
    print(f"pemj: {args.run_dir}: {state}", file=sys.stderr)
    return 0
