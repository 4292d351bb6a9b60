"""What every backend shares: one run executed (or resumed) in its folder, the inputs prepared once for all
runs, a worker that watches its driver, and the crash logs and messages of a worker that died or went silent.
The timings here are read at call time (``grid_runs.SILENT_WARN_S`` in the other modules), so a test may shorten them.
"""

from __future__ import annotations

import contextlib
import faulthandler
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterator

from pemj.experiment.grid.plan import RunSpec
from pemj.experiment.grid.records import record_driver
from pemj.experiment.runlog import Locked, RunLog

CRASH_LOG_SUFFIX = ".crash.log"
"""A local worker's fatal-error log, beside its run folder (``GRID/exp0/seed0.crash.log``): Python's faulthandler
writes every thread's stack there if the process dies of SIGSEGV, SIGFPE, SIGABRT, SIGBUS or SIGILL (a crash in C
code: MuJoCo, Mesa, BLAS, numba, the Adadelta kernel), so such a crash names where it happened, and when the driver
asks a silent worker where it is (:data:`STACK_SIGNAL`). Removed when the worker ends with nothing written to it;
kept (appended to) otherwise."""


PROGRESS_EVERY = 10
"""Iterations between progress messages from a local worker or a Ray task."""


POLL_SECONDS = 0.2


SILENT_WARN_S = 300.0
"""A local worker that is alive but has sent nothing for this long (a run's iteration takes well under a second, and
it reports every :data:`PROGRESS_EVERY`) is reported as silent, once per silence, and asked for its threads' stacks
(:data:`STACK_SIGNAL`, into its crash log)."""


SILENT_STOP_S = 1800.0
"""A local worker silent for this long is taken as hung: it is killed and its run is failed (recorded finished if
its run.json says it finished), so that the grid goes on with the other runs and ends instead of waiting forever;
the same command resumes the run from its checkpoint."""


DRAIN_S = 5.0
"""Seconds the driver reads the pipe of a worker it found ended for what it sent last (its report): what it sent
before it ended is in the pipe already, so the read ends at the pipe's end of file at once, unless a process the
worker left behind holds the pipe open."""


DRIVER_SILENT_S = SILENT_WARN_S
"""Seconds the local driver's own loop may stop before its threads' stacks are written to stderr
(:func:`_driver_watchdog`): the loop passes every :data:`POLL_SECONDS` or so."""


DRIVER_TICK_S = 10.0
"""Seconds between re-arms of the driver's watchdog timer (re-arming starts a thread, so not every pass)."""


STACK_WAIT_S = 1.0
"""Seconds the driver gives a hung worker to write its stacks before it kills it."""


STACK_SIGNAL = signal.SIGUSR1
"""The signal on which a local worker writes every thread's Python stack into its crash log and goes on
(faulthandler): what the driver sends a silent worker."""


def execute_run(spec: RunSpec, folder: Path, progress: Callable[[int, dict], None] | None = None,
                on_checkpoint: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run (or resume) one spec in ``folder``; returns {"status", "error", "wall_s", "iterations"}.

    ``progress(iteration, row)`` after each iteration; ``on_checkpoint(iteration)`` after each
    checkpoint is on disk (:func:`pemj.experiment.loop.run_experiment`).

    Never raises for a failing run: the error is returned, and recorded in the run's run.json.
    """
    started = time.perf_counter()
    try:
        from pemj.experiment.loop import needs_gl, resume_run, start_run
        from pemj.world.gl import ensure_backend

        config = spec.config()
        ensure_backend(required=needs_gl(config))
        log = RunLog(folder)
        phase = log.phase()

        def recorded(iteration: int) -> None:  # before any listener ships the folder (the Ray backend)
            record_driver(spec, folder)
            if on_checkpoint is not None:
                on_checkpoint(iteration)

        if phase == "finished":
            info = log.read_info()
        elif phase == "new":
            info = start_run(config, folder, progress, on_checkpoint=recorded)
        else:
            info = resume_run(folder, progress, on_checkpoint=recorded)
        info = record_driver(spec, folder) or info
        if spec.compress:
            RunLog(folder).compress_metrics()
        return {"status": "finished", "error": None, "wall_s": time.perf_counter() - started,
                "iterations": info.get("iterations_done")}
    except Locked as error:  # another process writes the folder: it is not this run's to mark
        return {"status": "busy", "error": str(error), "wall_s": time.perf_counter() - started, "iterations": None}
    except Exception as error:  # one failing run must never stop the grid
        message = f"{type(error).__name__}: {error}".splitlines()[0]
        RunLog(folder).mark_failed(message)
        return {"status": "failed", "error": message, "wall_s": time.perf_counter() - started, "iterations": None}


DRIVER_GONE = "its grid's driver ended"
"""Why a local worker's run stopped when its pipe to the driver broke (the driver was killed): the run is marked
interrupted with this cause, resumable, and the worker exits instead of running on with no one to report to."""


DRIVER_WATCH_S = 0.5
"""How often a local worker's watcher looks whether its driver is still there (the pipe's reading end open)."""


def watch_driver(channel: Any, gone: threading.Event) -> threading.Event:
    """Start a thread that sets ``gone`` once no one reads ``channel`` any more (the driver ended, even by SIGKILL:
    the kernel closes its end, and the sending end then polls as an error), looking every :data:`DRIVER_WATCH_S`;
    the worker stops at the end of the iteration under way (:func:`_local_worker`). Returns an event that stops the
    thread when set."""
    import select

    stop = threading.Event()
    poller = select.poll()
    poller.register(channel.fileno(), select.POLLERR | select.POLLHUP)

    def watch() -> None:
        while not stop.is_set():
            if poller.poll(DRIVER_WATCH_S * 1000):
                gone.set()
                return

    threading.Thread(target=watch, name="pemj-driver-watch", daemon=True).start()
    return stop


def crash_log_path(folder: Path) -> Path:
    """Where a local worker running the run in ``folder`` logs a fatal error (:data:`CRASH_LOG_SUFFIX`)."""
    return folder.with_name(folder.name + CRASH_LOG_SUFFIX)


@contextlib.contextmanager
def crash_log(path: Path) -> Iterator[None]:
    """While inside, a fatal signal writes every thread's Python stack to ``path`` (appended), and so does
    :data:`STACK_SIGNAL`, after which the process goes on; the file is removed on the way out if nothing was
    written to it. :data:`STACK_SIGNAL` is ignored from the moment before its handler is set and stays ignored after
    (a late request must not end the process by the signal's default action); call it in the main thread."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as handle:
        signal.signal(STACK_SIGNAL, signal.SIG_IGN)
        faulthandler.enable(file=handle, all_threads=True)
        faulthandler.register(STACK_SIGNAL, file=handle, all_threads=True)
        try:
            yield
        finally:
            faulthandler.unregister(STACK_SIGNAL)
            faulthandler.disable()
    with contextlib.suppress(OSError):
        if path.stat().st_size == 0:
            path.unlink()


def worker_exit_error(exitcode: int | None, crash_log_file: Path, since: int = 0) -> str:
    """The one-line error of a local worker that ended without reporting: the signal that killed it (a negative
    ``exitcode``) or its exit code, where its stack was logged (if the log grew past ``since`` bytes, its size
    when the worker started), and how to go on."""
    if exitcode is not None and exitcode < 0:
        try:
            how = f"was killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            how = f"was killed by signal {-exitcode}"
    else:
        how = f"exited with code {exitcode}"
    where = f"; its stack is in {crash_log_file}" if _file_size(crash_log_file) > since else ""
    return (f"worker process {how} before reporting{where}; the same command resumes the run from its last "
            "checkpoint")


def ask_for_stacks(process: Any, armed: bool) -> bool:
    """Ask a live local worker to write its threads' stacks into its crash log (:data:`STACK_SIGNAL`); only once it
    said its handler is set (``armed``: its ``armed`` message), since before the signal would end it. Returns
    whether the signal was sent."""
    if not armed or process.pid is None:
        return False
    try:
        os.kill(process.pid, STACK_SIGNAL)
    except OSError:  # it ended meanwhile; the driver sees that on its next look
        return False
    return True


def silent_worker_error(silent_s: float, crash_log_file: Path, since: int = 0) -> str:
    """The one-line error of a worker stopped after :data:`SILENT_STOP_S` without a message (its stacks named if
    its crash log grew past ``since`` bytes)."""
    where = f"; its stacks are in {crash_log_file}" if _file_size(crash_log_file) > since else ""
    return (f"worker process sent no progress for {silent_s / 60.0:.1f} min and was stopped as hung{where}; the same "
            "command resumes the run from its last checkpoint")


def prepare_inputs(specs: list[RunSpec], on_event: Callable[[str, str, Any], None] | None = None
                   ) -> dict[str, Path]:
    """Prepare, once and in this process, what the runs read (:func:`pemj.experiment.preparation.prepare`: dataset,
    CAE, reference levels), so that the workers find it in the cache instead of all building it at once.
    ``on_event("preparing", stage, None)`` hears each stage as it begins (``dataset``, ``cae``, ``references``),
    and ``on_event("preparing", stage, (done, total))`` the progress of a stage that works (a scan, a training).

    Returns the cache files the runs read, keyed by their path relative to the cache folder.
    """
    def stage(name: str) -> Callable[[int, int], None] | None:
        if on_event is None:
            return None
        on_event("preparing", name, None)
        return lambda done, total: on_event("preparing", name, (done, total))

    from pemj.experiment.loop import needs_gl
    from pemj.world.gl import ensure_backend

    ensure_backend(required=any(needs_gl(spec.config()) for spec in specs))
    from pemj.common.cache import cache_dir
    from pemj.experiment.preparation import prepare, resolve

    worlds = {}
    for spec in specs:
        config = spec.config()
        key = (config.sim, config.dataset, config.cae, config.models, config.memory.capacity,
               config.run.reference_updates)
        worlds.setdefault(key, config)
    files: dict[str, Path] = {}
    for config in worlds.values():
        for path in prepare(resolve(config), stage).files:
            if path.is_relative_to(cache_dir()):
                files[path.relative_to(cache_dir()).as_posix()] = path
    return files


def _file_size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0
