"""``pemj verify``: a run's first iterations rerun and compared."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pemj.cli.plan import _numerics_line
from pemj.cli.progress import _preparation, _progress_bar, _world_label
from pemj.cli.registry import _command


@_command("verify")
def _cmd_verify(args: argparse.Namespace) -> int:
    from pemj.world.gl import ensure_backend

    ensure_backend(required=False)
    from pemj.experiment.runlog import RunLog
    from pemj.experiment.verify import (numerics_side_by_side, rerun_config, rows_to_verify, verify_run,
                                        version_differences)

    from pemj.experiment.preparation import check_recorded_update_path, resolve

    folder = Path(args.run_dir)
    recorded = RunLog(folder).read_info()
    rows = rows_to_verify(folder, args.iterations)
    check_recorded_update_path(recorded)
    resolved = resolve(rerun_config(folder, rows))  # every input checked before the rerun is announced
    for change in version_differences(recorded):
        print(f"pemj: warning: {change} since the run was made; its bits may differ for that alone "
              "(install the run's versions with pip install -c constraints.txt, README)", file=sys.stderr)
    print(f"pemj: verify: rerunning the first {rows} iterations of {folder} with its own settings "
          f"(numerics here: {_numerics_line()})", file=sys.stderr, flush=True)
    sim = RunLog(folder).read_config().get("sim", {})
    close, update = _progress_bar(rows, 0, _world_label(sim.get("world", "gantry"), sim.get("scene")))
    try:
        result = verify_run(folder, rows, update, _preparation, resolved=resolved)
    finally:
        close()
    if result.test_set_file:
        print(f"pemj: verify: the scan is not cached here; the rerun read its test-set file {result.test_set_file} "
              "(the test frames; the CAE, reference levels and goals as recorded) instead", file=sys.stderr)
    competence = f" and {result.competence_rows} competence rows" if result.competence_rows else ""
    if result.identical:
        print(f"identical: {result.rows} rows{competence}")
        return 0
    if result.first is None:
        iteration, column, ours, theirs = result.competence_first
        print(f"differs: the metrics are identical ({result.rows} rows), competence.csv is not: at iteration "
              f"{iteration}, column {column}: the run has {ours}, the rerun {theirs}")
    else:
        row, column, ours, theirs = result.first
        print(f"differs: row {row} (iteration {row}), column {column}: the run has {ours}, the rerun {theirs}; "
              f"largest relative difference over the {result.rows} rows: {result.largest_relative:.3g}")
    print("\n".join(numerics_side_by_side(result.recorded, result.rerun)))
    return 1
