"""The experiment grid: every (experiment config, seed) pair as its own run folder.

``pemj grid --configs configs/exp*.yaml --seeds 5`` (or ``--seeds 1000-1002,2000``) lays out
``GRID_DIR/<experiment>/seed<N>/`` (each a normal run folder, see :mod:`pemj.experiment.runlog`) and runs them

* locally (default): one process per run, started with ``spawn`` so that each has its own
  GL context and nothing is shared by fork; at most ``--workers`` at a time (default: the
  number of cores). A run that crashes, even its whole process, is reported and the others go on.
* on Ray (``--backend ray [--address ADDR]``): the same runs as Ray tasks; each task gets the
  run folder as it stands (so killed runs resume), the dataset and CAE from the driver through
  the object store, sends its progress and, after each checkpoint, its folder back through a Ray
  queue, and returns the finished folder; the driver writes them into the same layout.

The grid is resumable: finished runs are skipped, killed or failed ones restart from their
last checkpoint. ``GRID_DIR/grid.json`` records every run's status, error and wall time.
"""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path
from typing import Any, Callable

from pemj.common.errors import PemjError
from pemj.common.files import recover_folder_swap
from pemj.experiment.grid.local import _sigterm_raises, run_local
from pemj.experiment.grid.plan import RunSpec, parse_seeds, plan_grid, run_folder_name, run_folders
from pemj.experiment.grid.ray_tasks import ray_connection, run_ray
from pemj.experiment.grid.records import GRID_FILE, GridRecord, _grid_lock, check_coherent
from pemj.experiment.grid.runs import prepare_inputs
from pemj.experiment.runlog import RunLog

__all__ = ["GRID_FILE", "GridRecord", "RunSpec", "parse_seeds", "plan_grid", "run_folder_name", "run_folders",
           "run_grid"]
"""What a caller of the grid needs: the plan (``plan``), the records (``records``) and :func:`run_grid`. The
backends (``local``, ``ray_tasks``) and what they share (``runs``) are modules of their own."""


def run_grid(specs: list[RunSpec], out: str | Path, workers: int | None = None, backend: str = "local",
             address: str | None = None, on_event: Callable[[str, str, Any], None] | None = None,
             stream_rows: bool = False, driver_watchdog: bool = False) -> dict[str, Any]:
    """Run every spec not yet finished; returns grid.json's content.

    ``on_event(kind, run_name, payload)`` hears ``preparing`` (run_name: the preparation stage, before any run),
    ``start``, ``progress`` (the iteration, every
    :data:`pemj.experiment.grid.runs.PROGRESS_EVERY`), ``checkpoint`` (Ray), ``finished``, ``failed``, ``busy``,
    ``skipped`` and ``silent`` (a
    local worker alive but quiet for :data:`pemj.experiment.grid.runs.SILENT_WARN_S`; payload ``{"silent_s", "pid",
    "stacks"}``); with
    ``stream_rows``, also ``row`` after every iteration of every run, its payload the metrics row (a dict: the
    columns of metrics.csv, ``goal_error`` None on a random command), for a logger such as
    ``wandb.log(row, step=row["iteration"])``.

    ``driver_watchdog`` (local backend; ``pemj grid`` sets it): if the driver's own loop stops for
    :data:`pemj.experiment.grid.runs.DRIVER_SILENT_S`, its stacks go to stderr (:func:`_driver_watchdog`: it takes
    faulthandler's one timer).

    Bad arguments and an unreachable Ray cluster fail before anything is written; a run this machine cannot do
    or whose inputs are wrong (:func:`pemj.experiment.preparation.resolve`: ``cae.device`` cuda without a GPU,
    ``run.tensorboard`` without the package, a missing scene or dataset) was refused by :func:`plan_grid`, which
    made ``specs``; each worker resolves its own run again where it runs (its cache folder may be another).
    With ``run.tensorboard``, each run writes its events into its own folder
    (``GRID_DIR/<experiment>/seed<N>/``), so ``tensorboard --logdir GRID_DIR`` shows them all.
    """
    out = Path(out)
    on_event = on_event or (lambda kind, name, payload: None)
    if workers is None:
        workers = os.cpu_count() or 1
    if workers < 1:
        raise PemjError(f"--workers must be at least 1, not {workers}")
    if backend not in ("local", "ray"):
        raise PemjError(f"--backend must be local or ray, not {backend}")
    if out.exists() and not out.is_dir():
        raise PemjError(f"--out {out} is a file, not a folder; pass a folder")
    for spec in specs:
        recover_folder_swap(out / spec.folder)
    finished = {spec.name for spec in specs if RunLog(out / spec.folder).phase() == "finished"}
    todo = [spec for spec in specs if spec.name not in finished]
    check_coherent(specs, out)
    connection = ray_connection(address) if backend == "ray" and todo else contextlib.nullcontext()
    with connection, _grid_lock(out):
        record = GridRecord(out, specs, backend, workers)
        for spec in specs:
            if spec.name in finished:
                if spec.compress:  # a worker lost between its run's end and the compression left it undone
                    with contextlib.suppress(PemjError):
                        RunLog(out / spec.folder).compress_metrics()
                record.update(spec.name, status="finished", ran_this_session=False)
                on_event("skipped", spec.name, None)
        started = time.perf_counter()
        try:
            with _sigterm_raises():
                if todo:
                    inputs = prepare_inputs(todo, on_event)
                    if backend == "local":
                        run_local(todo, out, workers, record, on_event, stream_rows, driver_watchdog)
                    else:
                        run_ray(todo, out, inputs, record, on_event, stream_rows)
        except BaseException:
            record.finish(time.perf_counter() - started, interrupted=True)
            raise
        record.finish(time.perf_counter() - started)
    return record.data
