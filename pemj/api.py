"""pemj from Python: what the CLI does, as documented functions (each a thin wrapper over what it calls).

::

    import pemj

    config = pemj.make_config("configs/tiny.yaml", overrides={"goals.fixed": True, "run.seed": 3})
    run = pemj.run_experiment(config, "runs/fixed-seed3")       # pemj run
    run.metrics                                                 # one row per iteration
    pemj.run_grid(["configs/exp0.yaml", "configs/exp1.yaml"], "runs/grid", seeds=5)   # pemj grid
    table = pemj.load_grid_metrics("runs/grid")                 # every run's rows, one table
    pemj.build_report("runs/grid")                              # pemj report
    pemj.build_worlds_report({"gantry": "runs/grid", "lookup": "runs/grid-lookup"}, "runs/worlds")  # --worlds

Metrics come as a :class:`pandas.DataFrame` where pandas is installed (``pip install 'pemj[pandas]'``)
and otherwise as a dict of numpy arrays, column name → (rows,) array; ``as_frame`` forces either.
Columns are :func:`pemj.experiment.runlog.metric_columns` (float64; empty cells are NaN).

Overrides are dotted keys, given as a mapping (``{"monitor.min_dwell": 20}``) or as ``--set``
strings (``["monitor.min_dwell=20"]``); they are checked like the CLI's, and bad input raises
:class:`~pemj.common.errors.PemjError` with the same one-line message.

**Extension point: goal selection.** ``run_experiment(..., goal_selector=factory)`` replaces the
paper's rule (:class:`pemj.motivation.monitor.GoalSelector`) by ``factory(n_goals, monitor_config, rng)``, an
object with ``select(slopes) -> goal``, ``state()`` and ``restore(state)``
(:class:`pemj.motivation.monitor.GoalSelection`); ``rng`` is the run's seeded ``goals`` stream. Everything else
of the loop stays as it is, and run.json records the factory's name as ``goal_selector``.
A rule may also have ``observe(goal, error)`` (every iteration's goal error, None on a random command) and
``wants_current_errors = True`` (``select`` then also gets ``current_errors``, every goal's error now), as the
built-in baselines do (:mod:`pemj.motivation.selection`). ``examples/custom_goal_selection.py`` shows one. Grids run the
rule their configs name (``selection.goal_rule``: the paper's or a baseline's; docs/baselines.md).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from pemj.common.config import Config, Overrides, override_sets
from pemj.common.errors import PemjError
from pemj.motivation.monitor import GoalSelectorFactory

Metrics = Any
"""A :class:`pandas.DataFrame`, or a dict of column name → numpy array (see the module docstring)."""


@dataclass(frozen=True)
class Run:
    """A finished run: its folder, run.json's content and its metrics (one row per iteration)."""

    folder: Path
    info: dict[str, Any]
    metrics: Metrics


def make_config(*files: str | Path, overrides: Overrides | None = None) -> Config:
    """The defaults, then each YAML file in order, then the overrides (``pemj --config F --set K=V``)."""
    from pemj.common.config import build_config

    return build_config(list(files), override_sets(overrides))


def _frame_or_dict(columns: dict[str, np.ndarray], as_frame: bool | None) -> Metrics:
    if as_frame is False:
        return columns
    try:
        import pandas
    except ModuleNotFoundError:
        if as_frame:
            raise PemjError("as_frame=True needs pandas: pip install 'pemj[pandas]'") from None
        return columns
    return pandas.DataFrame(columns)


INTEGER_COLUMNS = ("iteration", "goal", "buffer_size", "samples", "memory_size")
"""metrics.csv columns that hold counts and indices: int64 in :func:`load_metrics`."""
BOOLEAN_COLUMNS = ("random_command", "mse_updated", "settled")
"""metrics.csv columns that hold flags (0 or 1): bool in :func:`load_metrics`."""
PER_GOAL_PREFIXES = ("slope_goal_", "buffer_goal_")
"""The per-goal columns (one per goal of the SOM), which :func:`load_metrics` can give in long form."""


def typed_metrics(columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``columns`` (float64, as :meth:`pemj.experiment.runlog.RunLog.read_metrics` reads them) with counts as int64 and
    flags
    as bool (:data:`INTEGER_COLUMNS`, :data:`BOOLEAN_COLUMNS`); the per-goal buffer lengths are counts too."""
    typed = dict(columns)
    for name, values in columns.items():
        if np.isnan(values).any():  # a column a file left empty stays float64 (NaN)
            continue
        if name in INTEGER_COLUMNS or name.startswith("buffer_goal_"):
            typed[name] = values.astype(np.int64)
        elif name in BOOLEAN_COLUMNS:
            typed[name] = values.astype(bool)
    return typed


def long_per_goal(columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The per-goal columns in long form: one row per (iteration, goal), columns ``iteration``, ``goal``,
    ``slope`` and ``buffer`` (the goal's error slope and buffer length), iteration-major."""
    goals = sorted(int(name[len("slope_goal_"):]) for name in columns if name.startswith("slope_goal_"))
    iterations = np.asarray(columns["iteration"]).astype(np.int64)
    buffers = np.stack([columns[f"buffer_goal_{g}"] for g in goals], axis=1).reshape(-1)
    return {"iteration": np.repeat(iterations, len(goals)),
            "goal": np.tile(np.array(goals, dtype=np.int64), len(iterations)),
            "slope": np.stack([columns[f"slope_goal_{g}"] for g in goals], axis=1).reshape(-1),
            "buffer": buffers if np.isnan(buffers).any() else buffers.astype(np.int64)}


def load_metrics(run_dir: str | Path, as_frame: bool | None = None, per_goal: str = "wide") -> Metrics:
    """The metrics of the run in ``run_dir`` (finished or not: the rows written so far).

    Counts and indices are int64, flags bool, the rest float64 (empty cells, such as ``goal_error`` on random
    commands, NaN); a DataFrame is indexed by ``iteration``. ``per_goal="long"`` gives instead the per-goal
    columns in long form (:func:`long_per_goal`: one row per iteration and goal, indexed by both)."""
    from pemj.experiment.runlog import RunLog

    if per_goal not in ("wide", "long"):
        raise PemjError(f"per_goal must be 'wide' or 'long', not {per_goal!r}")
    columns = RunLog(run_dir).read_metrics()
    table = long_per_goal(columns) if per_goal == "long" else typed_metrics(columns)
    frame = _frame_or_dict(table, as_frame)
    if isinstance(frame, dict):
        return frame
    return frame.set_index(["iteration", "goal"] if per_goal == "long" else "iteration")


def run_experiment(config: Config, out: str | Path, *, goal_selector: GoalSelectorFactory | None = None,
                   progress: Callable[[int, dict[str, Any]], None] | None = None, plots: bool = True,
                   as_frame: bool | None = None, show_progress: bool | None = None) -> Run:
    """Run one experiment into the new folder ``out`` (``pemj run --out``); returns the finished run.

    ``progress(iteration, row)`` is called after every iteration; ``plots`` makes the figures
    (``pemj plot``); ``goal_selector`` replaces the goal-selection rule (module docstring). ``show_progress``:
    a bar over the iterations (``tqdm.auto``: a widget in a notebook); None (default) shows one when the caller
    is interactive (a notebook or a terminal).
    """
    from pemj.world.gl import ensure_backend

    ensure_backend(required=False)  # a world that renders requires it (pemj.experiment.loop); look-up worlds do not
    from pemj.experiment.loop import start_run

    listen, close = _bar(config.run.iterations, 0, progress, show_progress)
    try:
        info = start_run(config, out, listen, goal_selector=goal_selector)
    finally:
        close()
    return _finished(Path(out), info, plots, as_frame)


def resume_experiment(run_dir: str | Path, *, goal_selector: GoalSelectorFactory | None = None,
                      progress: Callable[[int, dict[str, Any]], None] | None = None, plots: bool = True,
                      as_frame: bool | None = None, show_progress: bool | None = None) -> Run:
    """Continue a killed run from its last checkpoint (``pemj run --resume``), with the rule it started with;
    ``show_progress`` as for :func:`run_experiment`."""
    from pemj.world.gl import ensure_backend

    ensure_backend(required=False)  # a world that renders requires it (pemj.experiment.loop); look-up worlds do not
    from pemj.common.config import config_from_dict
    from pemj.experiment.loop import resume_run
    from pemj.experiment.runlog import RunLog

    log = RunLog(run_dir)
    total = config_from_dict(log.read_config(), str(Path(run_dir) / "config.yaml")).run.iterations
    listen, close = _bar(total, log.checkpoint_iteration(), progress, show_progress)
    try:
        info = resume_run(run_dir, listen, goal_selector=goal_selector)
    finally:
        close()
    return _finished(Path(run_dir), info, plots, as_frame)


def _bar(total: int, initial: int, progress: Callable[[int, dict[str, Any]], None] | None,
         show_progress: bool | None) -> tuple[Callable[[int, dict[str, Any]], None] | None, Callable[[], None]]:
    """(the loop's progress listener, a close function): ``progress`` as given, with a ``tqdm.auto`` bar over the
    iterations in front of it where :func:`_wants_progress` says so."""
    if not _wants_progress(show_progress):
        return progress, lambda: None
    from tqdm.auto import tqdm

    bar = tqdm(total=total, initial=initial, unit="it", desc="pemj run")

    def listen(iteration: int, row: dict[str, Any]) -> None:
        bar.update(iteration - bar.n)
        if progress is not None:
            progress(iteration, row)

    return listen, bar.close


def _finished(folder: Path, info: dict[str, Any], plots: bool, as_frame: bool | None) -> Run:
    if plots:
        from pemj.presentation.plots import plot_run

        plot_run(folder)
    return Run(folder, info, load_metrics(folder, as_frame))


def run_grid(configs: Iterable[str | Path], out: str | Path, *, seeds: int | str | Iterable[int] = 5,
             iterations: int | None = None,
             overrides: Overrides | None = None, workers: int | None = None, backend: str = "local",
             address: str | None = None, compress: bool = False,
             on_event: Callable[[str, str, Any], None] | None = None, stream_rows: bool = False,
             show_progress: bool | None = None, with_configs: Iterable[str | Path] = ()) -> dict[str, Any]:
    """Every config × seeds into ``out`` (``pemj grid``); returns grid.json's content. ``with_configs``: files
    layered on every config (``pemj grid --with``). ``seeds``: a count N
    (seeds 0..N−1), the seeds themselves (a list of ints) or a string of seeds and ranges (``"1000-1002,2000"``);
    a ``run.seed`` among ``overrides`` is refused (:func:`pemj.experiment.grid.parse_seeds`).

    Resumable like the CLI's: finished runs are skipped. ``on_event(kind, run_name, payload)``
    reports ``preparing`` (before any run; ``run_name`` is then the preparation stage: ``dataset``, ``cae`` or
    ``references``), ``start``, ``progress`` (payload: the iteration), ``finished``, ``skipped``, ``failed`` and
    ``silent`` (a worker alive but quiet for minutes: :data:`pemj.experiment.grid.runs.SILENT_WARN_S`); ``preparing``
    comes
    again
    with the payload (done, total) while a stage works (a scan, a CAE's training); with
    ``stream_rows`` also ``row`` after every iteration of every run, the payload that iteration's metrics row
    (:func:`pemj.experiment.grid.run_grid`). ``show_progress``: a bar over the grid's iterations (``tqdm.auto``, a
    widget in
    a notebook); None (default) shows one when the caller is interactive (a notebook or a terminal), and into a log
    file (stderr not a terminal) writes the command line's plain progress lines instead, every 30 s and at the end.
    A SIGTERM stops the workers and marks their runs, then ends the program as SIGTERM would, with one line that
    says how to go on (:func:`_ended_as_terminated`).

    The local backend starts each worker with ``spawn``, which imports the calling script again in the worker:
    in a script, call this under ``if __name__ == "__main__":`` (a call outside it is refused in one line).
    """
    from pemj.experiment.grid import plan_grid, run_grid as grid_run

    if backend == "local":
        _check_main_guard()
    specs = plan_grid([str(path) for path in configs], seeds, iterations, override_sets(overrides), compress,
                      [str(path) for path in with_configs])
    if show_progress is None and not _wants_progress(None) and not sys.stderr.isatty():
        from pemj.cli.progress import _GridProgress

        with _GridProgress(specs) as lines:  # into a log file: the CLI's plain lines, every 30 s and at the end
            def log(kind: str, name: str, payload: Any) -> None:
                lines.on_event(kind, name, payload)
                if on_event is not None:
                    on_event(kind, name, payload)

            return _ended_as_terminated(lambda: grid_run(specs, out, workers, backend, address, log, stream_rows),
                                        out)
    if not _wants_progress(show_progress):
        return _ended_as_terminated(lambda: grid_run(specs, out, workers, backend, address, on_event, stream_rows),
                                    out)
    from tqdm.auto import tqdm

    lengths = {spec.name: spec.config().run.iterations for spec in specs}
    reached: dict[str, int] = {}
    with tqdm(total=sum(lengths.values()), unit="it", desc="pemj grid") as bar:
        def listen(kind: str, name: str, payload: Any) -> None:
            if kind in ("progress", "finished", "skipped"):
                done = payload if kind == "progress" else lengths[name]
                bar.update(max(done - reached.get(name, 0), 0))
                reached[name] = max(done, reached.get(name, 0))
            if on_event is not None:
                on_event(kind, name, payload)

        return _ended_as_terminated(lambda: grid_run(specs, out, workers, backend, address, listen, stream_rows),
                                    out)


def _ended_as_terminated(grid: Callable[[], dict[str, Any]], out: str | Path) -> dict[str, Any]:
    """``grid()``, where a SIGTERM, once the grid has stopped its workers and marked their runs, ends the process
    as SIGTERM ends any Python program that does not handle it: one line on stderr saying how to go on, then
    killed by the signal (exit status 143 in a shell), not a traceback through pemj's code. Where the program
    had its own SIGTERM handler, or this is not the main thread, the :class:`~pemj.common.errors.Terminated` is raised
    as it is."""
    import signal
    import threading

    from pemj.common.errors import Terminated

    main_thread = threading.current_thread() is threading.main_thread()
    default = main_thread and signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None)
    try:
        return grid()
    except Terminated:
        if not default:
            raise
        import os

        print(f"pemj: grid {out} terminated (SIGTERM); its unfinished runs are marked interrupted; the same call "
              "continues it from their last checkpoints", file=sys.stderr, flush=True)
        sys.stdout.flush()
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTERM)
        raise


def _wants_progress(progress: bool | None) -> bool:
    """Whether a long API call shows a bar: as asked, or by default when the caller is interactive (a notebook's
    kernel, or an interactive interpreter on a terminal)."""
    if progress is not None:
        return bool(progress)
    import sys

    if "ipykernel" in sys.modules:
        return True
    return bool(getattr(sys, "ps1", None)) and sys.stderr.isatty()


def _check_main_guard() -> None:
    """Refuse a :func:`run_grid` called from a script's top level outside ``if __name__ == "__main__":`` (each
    spawned worker would run the script, and the grid, again), or from inside a worker doing just that."""
    import ast
    import inspect
    import multiprocessing
    import sys

    if multiprocessing.parent_process() is not None and getattr(sys.modules.get("__mp_main__"), "__file__", None):
        raise PemjError("pemj.run_grid was called in a grid worker re-running the script: put the call under "
                        'if __name__ == "__main__":')
    script = getattr(sys.modules.get("__main__"), "__file__", None)
    if not script:
        return  # an interactive session or a notebook: nothing is re-run
    script = str(Path(script).resolve())
    frame = inspect.currentframe()
    line = None
    while frame is not None:
        code = frame.f_code
        if code.co_name == "<module>" and str(Path(code.co_filename).resolve()) == script:
            line = frame.f_lineno
        frame = frame.f_back
    if line is None:
        return
    try:
        tree = ast.parse(Path(script).read_text())
    except (OSError, SyntaxError, ValueError):
        return

    def guards(node: ast.AST) -> bool:
        if not isinstance(node, ast.If) or not isinstance(node.test, ast.Compare):
            return False
        sides = [node.test.left, *node.test.comparators]
        names = {side.id for side in sides if isinstance(side, ast.Name)}
        texts = {side.value for side in sides if isinstance(side, ast.Constant)}
        return names == {"__name__"} and texts == {"__main__"}

    if not any(guards(node) and node.lineno <= line <= (node.end_lineno or node.lineno) for node in tree.body):
        raise PemjError(f"pemj.run_grid starts each worker with spawn, which runs {Path(script).name} again in the "
                        f"worker; put the code that calls it (line {line}) under if __name__ == \"__main__\":")


def load_grid_metrics(grid_dir: str | Path, as_frame: bool | None = None, finished_only: bool = True) -> Metrics:
    """Every run of a grid in one table: columns ``experiment`` and ``seed``, then the metrics, typed as
    :func:`load_metrics` types them (counts and indices int64, flags bool); a DataFrame is indexed by
    ``(experiment, seed, iteration)``, as a run's by ``iteration``.

    ``finished_only``: leave out runs that are not finished (killed, failed, still running).
    Runs with different goal counts share the columns they have; the others are missing. A count or flag column
    with missing values (``goal`` of a random motor babbler, which pursues none) is float64 with NaN in the
    dict, and pandas' nullable ``Int64`` or ``boolean`` in a DataFrame.
    """
    from pemj.experiment.grid import run_folders
    from pemj.experiment.runlog import RunLog

    grid_dir = Path(grid_dir)
    if not grid_dir.is_dir():
        raise PemjError(f"{grid_dir} is not a folder; pass the --out folder of 'pemj grid'")
    tables = []
    for folder in run_folders(grid_dir):
        if finished_only and RunLog(folder).phase() != "finished":
            continue
        metrics = typed_metrics(RunLog(folder).read_metrics())
        rows = len(metrics["iteration"])
        seed = int(RunLog(folder).read_info().get("seed", -1))
        tables.append({"experiment": np.full(rows, folder.parent.name, dtype=object),
                       "seed": np.full(rows, seed, dtype=np.int64), **metrics})
    if not tables:
        raise PemjError(f"{grid_dir} holds no {'finished ' if finished_only else ''}run "
                        "(expected <experiment>/seed<N>/run.json); run 'pemj grid' first")
    names = list(dict.fromkeys(name for table in tables for name in table))
    columns = {}
    for name in names:
        parts = [table[name] if name in table else np.full(len(table["seed"]), np.nan) for table in tables]
        if len({part.dtype for part in parts}) > 1:  # a count or flag with missing values in some run
            parts = [part.astype(np.float64) for part in parts]
        columns[name] = np.concatenate(parts)
    frame = _frame_or_dict(columns, as_frame)
    if isinstance(frame, dict):
        return frame
    for name in frame.columns:
        counted = name in INTEGER_COLUMNS or name.startswith("buffer_goal_")
        if (counted or name in BOOLEAN_COLUMNS) and frame[name].dtype == np.float64 and frame[name].notna().any():
            frame[name] = frame[name].astype("Int64" if counted else "boolean")
    return frame.set_index(["experiment", "seed", "iteration"])


def build_report(grid_dir: str | Path) -> Path:
    """The grid's figures, tables, tests and markdown report (``pemj report``); returns report.md's path."""
    from pemj.presentation.report import build_report as report

    return report(grid_dir)


def build_worlds_report(worlds: Mapping[str, str | Path], out: str | Path, experiments: Iterable[str] | None = None,
                        seeds: int | None = None) -> Path:
    """Two worlds' grids side by side (``pemj report --worlds NAME=GRID_DIR NAME=GRID_DIR --out OUT``): ``worlds``
    maps each world's name to its grid folder; ``experiments`` and ``seeds`` (seeds 0..seeds−1) choose the runs
    (:mod:`pemj.presentation.worlds_report`). Returns report.md's path."""
    from pemj.presentation.worlds_report import build_worlds_report as report

    return report([f"{name}={folder}" for name, folder in worlds.items()], out,
                  list(experiments) if experiments is not None else None, seeds)
