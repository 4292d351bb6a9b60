"""``pemj grid``: experiments × seeds, locally or on Ray, resumable."""

from __future__ import annotations

import argparse

from pemj.cli.arguments import _shortcut_sets
from pemj.cli.progress import _GridProgress
from pemj.cli.registry import _command
from pemj.common.errors import Terminated


@_command("grid")
def _cmd_grid(args: argparse.Namespace) -> int:
    from pemj.experiment.grid import plan_grid, run_grid

    specs = plan_grid(args.configs, args.seeds, args.iterations, [*args.sets, *_shortcut_sets(args)], args.compress,
                      args.with_configs)
    try:
        with _GridProgress(specs) as progress:
            data = run_grid(specs, args.out, args.workers, args.backend, args.address, progress.on_event,
                            driver_watchdog=True)
    except KeyboardInterrupt as stop:  # the workers are stopped and their runs marked: say how to go on
        how = "terminated (SIGTERM)" if isinstance(stop, Terminated) else "interrupted"
        raise type(stop)(f"grid {args.out} {how}; its unfinished runs are marked interrupted; the same command "
                         "continues it from their last checkpoints") from None
    failed = {name: run for name, run in data["runs"].items() if run.get("status") != "finished"}
    print(f"pemj: grid {args.out}: {len(specs) - len(failed)} of {len(specs)} runs finished "
          f"(wall {data['wall_s']:.0f} s, sum of this session's run times {data['run_wall_s_sum']:.0f} s)")
    for name, run in failed.items():
        print(f"  {'not run' if run.get('status') == 'busy' else 'failed'}: {name}: {run.get('error')}")
    return 1 if failed else 0
