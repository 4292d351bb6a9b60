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
import faulthandler
import io
import json
import multiprocessing
import multiprocessing.connection
import os
import pickle
import signal
import socket
import struct
import sys
import tarfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import yaml

from pemj.common import numerics
from pemj.common.config import Config, build_config, config_from_dict, config_to_dict
from pemj.common.errors import PemjError, Terminated
from pemj.common.files import (atomic_write_bytes, atomic_write_text, prepare_folder, recover_folder_swap,
                               staging_folder, swap_in_folder)
from pemj.experiment.runlog import RUN_FILE, Locked, RunLock, RunLog, command_line

GRID_FILE = "grid.json"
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
RAY_CONNECT_TIMEOUT_S = 5.0
"""How long ``--address`` may take to accept a TCP connection before the grid gives up."""


@dataclass(frozen=True)
class RunSpec:
    """One run of the grid: which configs, which seed, where (relative to the grid folder).

    ``resolved`` is the full configuration, resolved on the driver, so that a worker on another
    machine needs none of the driver's files.
    """

    experiment: str
    config_files: tuple[str, ...]
    sets: tuple[str, ...]
    seed: int
    folder: str
    resolved: dict = field(default_factory=dict, compare=False)
    compress: bool = False
    """Gzip the finished run's metrics (metrics.csv → metrics.csv.gz), e.g. for a grid that is committed."""
    command: str = ""
    """The command that started the grid, on the driver (``pemj grid …``): what run.json records as ``command``,
    also where a worker was started otherwise (a Ray worker's own command line is Ray's)."""
    driver_cache: str = ""
    """pemj's cache folder on the driver: a run made on another node records its CAE file there, as the driver's
    copy of the cache names it (the node's own path goes to ``cae.cae_file_on_node``)."""

    def config(self) -> Config:
        return config_from_dict(self.resolved, f"the grid's config for {self.folder}")

    @property
    def name(self) -> str:
        return self.folder


def run_folder_name(experiment: str, seed: int) -> str:
    """Where a grid keeps a run, relative to the grid folder: ``<experiment>/seed<N>``."""
    return f"{experiment}/seed{seed}"


def run_folders(grid_dir: str | Path) -> list[Path]:
    """Every run folder of a grid (each holding run.json), sorted by path; finished or not."""
    return sorted(path.parent for path in Path(grid_dir).glob(f"*/seed*/{RUN_FILE}"))


MAX_GRID_SEED = 2 ** 32 - 1
"""The largest seed a grid accepts (run seeds are unsigned 32-bit, as NumPy's SeedSequence entropy)."""


MAX_GRID_SEEDS = 10_000
"""The most seeds a grid takes per experiment (a count beyond it is a typo, not a grid that could finish)."""


def parse_seeds(seeds: int | str | Iterable[int]) -> list[int]:
    """The seeds a grid runs, in order and without repeats.

    An int N, or a string of one number, means seeds 0..N−1 (the first N); a string with ranges and lists,
    ``"1000-1002,2000"``, names the seeds themselves (``"7-7"`` is seed 7 alone); an iterable of ints names
    them too. Refuses an empty choice, negative or too large seeds, and malformed strings, in one line.
    """
    if isinstance(seeds, bool):
        raise PemjError(f"--seeds must be a count or a list of seeds, not {seeds!r}")
    if isinstance(seeds, int) or (isinstance(seeds, str) and seeds.strip().isdigit()):
        count = int(seeds)
        if not 1 <= count <= MAX_GRID_SEEDS:
            raise PemjError(f"--seeds must be a count from 1 to {MAX_GRID_SEEDS:,} (or seeds like 1000-1002), "
                            f"not {count}")
        return list(range(count))
    if isinstance(seeds, str):
        chosen: list[int] = []
        for part in seeds.replace(" ", "").split(","):
            low, dash, high = part.partition("-")
            if not low.isdigit() or (dash and not high.isdigit()):
                raise PemjError(f"--seeds {seeds!r}: {part!r} is neither a seed nor a range like 1000-1002 "
                                "(give a count, e.g. 5, or seeds and ranges, e.g. 1000-1002,2000)")
            first, last = int(low), int(high) if dash else int(low)
            if last < first:
                raise PemjError(f"--seeds {seeds!r}: the range {part} runs backwards; write {last}-{first}")
            if last - first >= MAX_GRID_SEEDS:
                raise PemjError(f"--seeds {seeds!r}: the range {part} holds more than {MAX_GRID_SEEDS:,} seeds")
            chosen.extend(range(first, last + 1))
    else:
        try:
            chosen = [int(seed) for seed in seeds]
        except (TypeError, ValueError):
            raise PemjError(f"seeds must be a count, a string like '1000-1002,2000' or a list of ints, not "
                            f"{seeds!r}") from None
    if not chosen:
        raise PemjError("--seeds chose no seed; give a count, e.g. 5, or seeds, e.g. 1000-1002,2000")
    outside = [seed for seed in chosen if not 0 <= seed <= MAX_GRID_SEED]
    if outside:
        raise PemjError(f"--seeds must lie in 0..{MAX_GRID_SEED}, not {outside[0]}")
    return list(dict.fromkeys(chosen))


def plan_grid(config_files: Iterable[str], seeds: int | str | Iterable[int], iterations: int | None = None,
              sets: Iterable[str] = (), compress: bool = False, with_configs: Iterable[str] = ()) -> list[RunSpec]:
    """The runs of a grid, validated up front so that a bad config fails before anything runs.

    ``with_configs``: config files layered on every experiment's own, in order (``pemj grid --with``, as
    ``pemj run --config EXP --config WITH``), e.g. ``configs/authors.yaml``; the experiment is still named
    after its own file.

    ``seeds``: :func:`parse_seeds`' count or choice. Seed-major order (every experiment's first seed, then
    every second one, ...), so that a grid cut short still covers every experiment. A ``run.seed`` among
    ``sets`` is refused: the grid sets each run's seed.
    """
    config_files = [str(Path(path)) for path in config_files]
    if not config_files:
        raise PemjError("--configs matched no file; pass e.g. --configs configs/exp*.yaml")
    chosen = parse_seeds(seeds)
    sets = list(sets)
    if any(assignment.replace(" ", "").startswith("run.seed=") for assignment in sets):
        raise PemjError("a grid sets each run's seed itself; choose the seeds with --seeds (a count, or seeds "
                        "like 1000-1002,2000), not --set run.seed")
    extra = sets + ([f"run.iterations={iterations}"] if iterations is not None else [])
    shared = tuple(str(Path(path)) for path in with_configs)
    stems = [Path(path).stem for path in config_files]
    if len(set(stems)) != len(stems):
        raise PemjError("two --configs files share a name; experiment folders are named after the files")
    from pemj.common.cache import cache_path
    from pemj.experiment.loop import check_world

    driver_cache = cache_path()  # named, not made: a plan that is refused leaves nothing behind
    specs = []
    for seed in chosen:
        for path, stem in zip(config_files, stems):
            sets_of_run = tuple(extra + [f"run.seed={seed}"])
            config = build_config([path, *shared], list(sets_of_run))
            check_world(config)
            resolved = config_to_dict(config)
            specs.append(RunSpec(stem, (path, *shared), sets_of_run, seed, run_folder_name(stem, seed), resolved,
                                 compress, command_line(), str(driver_cache)))
    return specs


def record_driver(spec: RunSpec, folder: Path) -> dict[str, Any] | None:
    """Make the run's run.json say what the grid's driver would: ``command`` the grid's command (the worker's own,
    where it differs, as ``worker_command``), and ``cae.cae_file`` the CAE's path in the driver's cache (the
    node's as ``cae.cae_file_on_node``); returns the updated run.json, or None where nothing changed."""
    from pemj.common.cache import cache_path

    log = RunLog(folder)
    try:
        info = log.read_info()
    except PemjError:
        return None
    changes: dict[str, Any] = {}
    if spec.command and info.get("command") != spec.command:
        changes.update(command=spec.command, worker_command=info.get("command"))
    cae = dict(info.get("cae") or {})
    local = str(cache_path())
    if spec.driver_cache and local != spec.driver_cache and str(cae.get("cae_file") or "").startswith(local):
        cae.update(cae_file=spec.driver_cache + cae["cae_file"][len(local):], cae_file_on_node=cae["cae_file"])
        changes["cae"] = cae
    return log.update_info(**changes) if changes else None


def execute_run(spec: RunSpec, folder: Path, progress: Callable[[int, dict], None] | None = None,
                on_checkpoint: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run (or resume) one spec in ``folder``; returns {"status", "error", "wall_s", "iterations"}.

    ``progress(iteration, row)`` after each iteration; ``on_checkpoint(iteration)`` after each
    checkpoint is on disk (:func:`pemj.experiment.loop.run_experiment`).

    Never raises for a failing run: the error is returned, and recorded in the run's run.json.
    """
    started = time.perf_counter()
    try:
        from pemj.world.gl import ensure_backend
        from pemj.experiment.loop import needs_gl, resume_run, start_run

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


def _local_worker(spec: RunSpec, folder: str, channel: Any, stream_rows: bool = False) -> None:
    """Body of one local worker process: runs the spec and reports through ``channel``, the sending end of its
    own pipe to the driver (:class:`_Mailbox`, :func:`send_message`), with ``stream_rows`` every metrics row too.
    If the driver is gone (the pipe is broken), the run stops at the end of its iteration, interrupted
    (:data:`DRIVER_GONE`)."""

    driver_gone = threading.Event()

    def progress(iteration: int, row: dict) -> None:
        if driver_gone.is_set():  # noticed by the watcher within DRIVER_WATCH_S, whatever the iteration's length
            raise Terminated(DRIVER_GONE)
        if stream_rows:
            send_message(channel, ("row", spec.name, dict(row)))
        if iteration % PROGRESS_EVERY == 0:
            send_message(channel, ("progress", spec.name, iteration))

    with crash_log(crash_log_path(Path(folder))):
        watcher = watch_driver(channel, driver_gone)
        try:
            send_message(channel, ("armed", spec.name, os.getpid()))  # the driver may now ask for its stacks
            result = execute_run(spec, Path(folder), progress)
            send_message(channel, ("done", spec.name, result))
        except KeyboardInterrupt:  # the driver stopped the grid or is gone: the run is marked interrupted
            return
        finally:
            watcher.set()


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

    from pemj.world.gl import ensure_backend
    from pemj.experiment.loop import needs_gl

    ensure_backend(required=any(needs_gl(spec.config()) for spec in specs))
    from pemj.common.cache import cache_dir
    from pemj.experiment.preparation import prepare

    worlds = {}
    for spec in specs:
        config = spec.config()
        key = (config.sim, config.dataset, config.cae, config.models, config.memory.capacity,
               config.run.reference_updates)
        worlds.setdefault(key, config)
    files: dict[str, Path] = {}
    for config in worlds.values():
        for path in prepare(config, stage).files:
            if path.is_relative_to(cache_dir()):
                files[path.relative_to(cache_dir()).as_posix()] = path
    return files


def _describe(spec: RunSpec) -> dict[str, Any]:
    """The spec as grid.json shows it (the resolved config is in each run's config.yaml)."""
    description = asdict(spec)
    description.pop("resolved")
    return description


class GridRecord:
    """grid.json: the plan and every run's outcome, rewritten atomically after each change.

    ``runs`` is this session's plan; a run an earlier session of the folder planned and this one does not (a grid
    of fewer configs or seeds into the same folder) keeps its record under ``other_runs``, unchanged, and returns
    to ``runs`` when a later plan holds it again.

    ``sessions`` counts the times the grid was started; ``session_history`` keeps each finished
    session's wall time and the sum of its runs' wall times (its parallel efficiency), and the
    top-level ``wall_s`` and ``run_wall_s_sum`` repeat the latest session's.
    """

    def __init__(self, out: Path, specs: list[RunSpec], backend: str, workers: int) -> None:
        self.path = out / GRID_FILE
        previous = json.loads(self.path.read_text()) if self.path.is_file() else {}
        history = list(previous.get("session_history", []))
        known = {**previous.get("other_runs", {}), **previous.get("runs", {})}
        planned = {spec.name for spec in specs}
        if not history and "wall_s" in previous:
            history.append({key: previous.get(key) for key in ("started", "backend", "workers", "wall_s",
                                                             "run_wall_s_sum")})
        self.data = {
            "backend": backend,
            "workers": workers,
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "sessions": previous.get("sessions", 0) + 1,
            "session_history": history,
            "runs": {spec.name: {**known.get(spec.name, {}), "spec": _describe(spec)} for spec in specs},
        }
        others = {name: run for name, run in known.items() if name not in planned}
        if others:
            self.data["other_runs"] = others
        self.write()

    def update(self, name: str, **fields: Any) -> None:
        self.data["runs"][name].update(fields)
        self.write()

    def finish(self, wall_s: float, interrupted: bool = False) -> None:
        """Close this session's record; ``interrupted``: it ended early (Ctrl-C, an error), and its runs'
        times count only the runs that finished."""
        ran = [run for run in self.data["runs"].values() if run.get("ran_this_session")]
        self.data["wall_s"] = round(wall_s, 3)
        self.data["run_wall_s_sum"] = round(sum(run.get("wall_s", 0.0) or 0.0 for run in ran), 3)
        self.data["session_history"].append({
            "started": self.data["started"], "backend": self.data["backend"], "workers": self.data["workers"],
            "wall_s": self.data["wall_s"], "run_wall_s_sum": self.data["run_wall_s_sum"], "runs": len(ran),
            "interrupted": interrupted})
        self.write()

    def write(self) -> None:
        atomic_write_text(self.path, json.dumps(self.data, indent=2) + "\n")


GRID_LOCK_FILE = ".grid.lock"
"""The grid folder's lock (a :class:`~pemj.experiment.runlog.RunLock` of its own name): one driver per grid folder."""


@contextlib.contextmanager
def _grid_lock(out: Path) -> Iterator[None]:
    """Make the grid folder and hold its lock while the grid runs: a second grid on the same folder is refused
    in one line before it writes anything (grid.json is one driver's)."""
    prepare_folder(out, "--out")
    with RunLock(out, GRID_LOCK_FILE, "another pemj grid"):
        yield


WORKER_STOP_S = 30.0
"""Seconds a stopped grid gives its workers to end their iteration and mark their runs before killing them."""


@contextlib.contextmanager
def _sigterm_raises() -> Iterator[None]:
    """While the grid runs, SIGTERM (kill, timeout, Slurm, systemd) raises :class:`~pemj.common.errors.Terminated` in
    the driver, as Ctrl-C raises KeyboardInterrupt, so that it stops its workers and records the session
    instead of vanishing and leaving them running. Only in the main thread and over the default handler."""
    import threading

    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) != signal.SIG_DFL:
        yield
        return

    def handle(signum: int, frame: Any) -> None:
        raise Terminated

    previous = signal.signal(signal.SIGTERM, handle)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_local(specs: list[RunSpec], out: Path, workers: int, record: GridRecord,
              on_event: Callable[[str, str, Any], None], stream_rows: bool = False,
              driver_watchdog: bool = False) -> None:
    """Run the specs as separate spawned processes, at most ``workers`` at once (``driver_watchdog``:
    :func:`_driver_watchdog`)."""
    context = multiprocessing.get_context("spawn")
    mailbox = _Mailbox(context)
    pending = list(specs)
    active: dict[str, tuple[Any, float]] = {}
    finished: set[str] = set()
    try:
        _run_local_loop(specs, out, workers, record, on_event, context, mailbox, pending, active, finished,
                        stream_rows, driver_watchdog)
    except BaseException:
        # No run may go on writing once the driver is gone: SIGTERM stops each worker's run at the end of its
        # iteration, marked interrupted (pemj.experiment.loop.InterruptAtIterationEnd); one that does not end is killed.
        # The pipes are read meanwhile, so that no worker waits on a full one, and a report that comes is kept.
        def keep_report(kind: str, name: str, payload: Any) -> None:
            if kind == "done" and name in active and name not in finished:
                finished.add(name)
                record.update(name, **payload)

        for process, _ in active.values():
            process.terminate()
        deadline = time.monotonic() + WORKER_STOP_S
        while time.monotonic() < deadline and any(process.is_alive() for process, _ in active.values()):
            for message in mailbox.receive(POLL_SECONDS):
                keep_report(*message)
        for name, (process, _) in active.items():
            if process.is_alive():
                process.kill()
            process.join(timeout=5)
            for message in mailbox.drain(name, DRAIN_S):  # what it sent as it ended
                keep_report(*message)
            if name not in finished:  # a run that reported stays as it reported
                record.update(name, status="interrupted", error="the grid was stopped; run the same command "
                                                                "again to continue it")
        mailbox.close_all()
        raise
    mailbox.close_all()


def _run_local_loop(specs, out, workers, record, on_event, context, mailbox, pending, active, finished,
                    stream_rows=False, driver_watchdog=False) -> None:
    """The body of :func:`run_local`: start workers, relay their events, detect the ones that died and the ones
    that went silent (:class:`_LocalRuns`); with ``driver_watchdog``, the driver's own stacks if this loop stops
    (:func:`_driver_watchdog`)."""
    runs = _LocalRuns(out, record, on_event, active, finished)
    with _driver_watchdog() if driver_watchdog else contextlib.nullcontext(lambda: None) as tick:
        while pending or active:
            tick()
            while pending and len(active) < workers:
                spec = pending.pop(0)
                runs.log_sizes[spec.name] = _file_size(crash_log_path(out / spec.folder))
                channel = mailbox.open(spec.name)
                process = context.Process(target=_local_worker,
                                          args=(spec, str(out / spec.folder), channel, stream_rows),
                                          name=f"pemj-{spec.name}", daemon=False)
                try:
                    process.start()
                finally:
                    channel.close()  # the worker holds its own copy: the pipe ends when the worker does
                active[spec.name] = (process, time.perf_counter())
                record.update(spec.name, status="running", ran_this_session=True)
                on_event("start", spec.name, None)
            for message in mailbox.receive(POLL_SECONDS):
                runs.take(*message)
            for name, (process, began) in list(active.items()):
                if process.is_alive():
                    continue
                process.join()
                for message in mailbox.drain(name, DRAIN_S):
                    runs.take(*message)
                if name not in finished:
                    runs.end_unreported(name, worker_exit_error(process.exitcode, crash_log_path(out / name),
                                                                runs.log_sizes.get(name, 0)), began)
                del active[name]
            runs.watch_silent()
            mailbox.keep_only(active)


_FRAME = struct.Struct("!Q")
"""Each message on a worker's pipe: its pickle's length in bytes (unsigned 64-bit, big-endian), then the pickle."""
READ_BYTES = 1 << 16
"""Most bytes the driver reads from one worker's pipe in one go (a pipe's buffer on Linux), so that a worker sending
a row every iteration cannot keep the driver from the others."""


def send_message(channel: Any, message: tuple[str, str, Any]) -> None:
    """Write ``message`` to a worker's pipe (``channel``: its sending end, a :class:`multiprocessing.connection.
    Connection`) as one frame (:data:`_FRAME`), from the calling thread; raises :class:`~pemj.common.errors.Terminated`
    (:data:`DRIVER_GONE`) if no one reads the pipe any more. Blocks while the pipe is full (64 KiB on Linux: the
    driver reads it within :data:`POLL_SECONDS` unless it is busy, or a slow listener holds it)."""
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    frame = memoryview(_FRAME.pack(len(data)) + data)
    try:
        while frame:
            frame = frame[os.write(channel.fileno(), frame):]
    except OSError as error:  # BrokenPipeError: the driver's end is closed, the driver gone
        raise Terminated(DRIVER_GONE) from error


class _Mailbox:
    """The local driver's ends of one pipe per worker (:func:`multiprocessing.Pipe`, one way), read without
    blocking.

    A pipe each, not one queue for all: a queue's write lock is shared by every process that writes it, so a
    worker killed while its sender thread held the lock would silence every other worker for the rest of the
    grid; and a worker whose pipe breaks knows the driver is gone (:func:`send_message`). The driver reads what
    the pipe holds and cuts it into frames itself, so half a message (a worker killed while writing one) never
    makes it wait: it is dropped when the pipe ends. A frame that cannot be unpickled ends its pipe too.
    """

    def __init__(self, context: Any) -> None:
        self._context = context
        self._readers: dict[str, Any] = {}
        self._pending: dict[str, bytearray] = {}

    def open(self, name: str) -> Any:
        """A new pipe for the worker of run ``name``; returns its sending end, for the worker (the driver closes its
        own copy once the worker has started, so that the pipe ends when the worker does)."""
        self.close(name)
        reader, writer = self._context.Pipe(duplex=False)
        self._readers[name] = reader
        self._pending[name] = bytearray()
        return writer

    def receive(self, timeout: float) -> list[tuple[str, str, Any]]:
        """The messages that came within ``timeout`` seconds (at most :data:`READ_BYTES` of each worker's), in each
        worker's order; a pipe found ended (its worker gone) is closed."""
        readers = {reader: name for name, reader in self._readers.items()}
        if not readers:
            time.sleep(timeout)
            return []
        messages = []
        for reader in multiprocessing.connection.wait(list(readers), timeout):
            messages.extend(self._read(readers[reader]))
        return messages

    def drain(self, name: str, timeout: float) -> list[tuple[str, str, Any]]:
        """Everything left in the pipe of the ended worker ``name``, read to its end (at most ``timeout`` seconds,
        should a process it left behind hold the pipe open); the pipe is closed after."""
        deadline = time.monotonic() + timeout
        messages = []
        while name in self._readers:
            left = deadline - time.monotonic()
            if left <= 0 or not multiprocessing.connection.wait([self._readers[name]], left):
                break
            messages.extend(self._read(name))
        self.close(name)
        return messages

    def keep_only(self, names: Iterable[str]) -> None:
        """Close the pipes of every worker not in ``names`` (the live ones): a worker the driver killed sends
        nothing that counts any more."""
        keep = set(names)
        for name in [name for name in self._readers if name not in keep]:
            self.close(name)

    def _read(self, name: str) -> list[tuple[str, str, Any]]:
        """Read what ``name``'s pipe holds (it is ready: this does not block) and return its whole frames."""
        try:
            chunk = os.read(self._readers[name].fileno(), READ_BYTES)
        except OSError:
            chunk = b""
        if not chunk:  # the pipe's end: its worker and every copy of its sending end are gone
            self.close(name)
            return []
        pending = self._pending[name]
        pending += chunk
        messages = []
        while len(pending) >= _FRAME.size:
            (length,) = _FRAME.unpack_from(pending)
            if len(pending) < _FRAME.size + length:
                break
            data = bytes(pending[_FRAME.size:_FRAME.size + length])
            del pending[:_FRAME.size + length]
            try:
                messages.append(pickle.loads(data))
            except Exception:  # a frame no driver can read: nothing more from this pipe can be trusted
                self.close(name)
                break
        return messages

    def close(self, name: str) -> None:
        """Close the driver's end of ``name``'s pipe, if it is open (a partial frame left in it is dropped)."""
        reader = self._readers.pop(name, None)
        self._pending.pop(name, None)
        if reader is not None:
            reader.close()

    def close_all(self) -> None:
        """Close every pipe."""
        for name in list(self._readers):
            self.close(name)


def _file_size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


@dataclass
class _LocalRuns:
    """The local driver's bookkeeping of its workers: which runs ended (``finished``, reported or not), when each
    was last heard from, which were warned as silent, which set their stack handler (``armed``), and each crash
    log's size when its worker started (so that an old log's stacks are not taken for a new crash's)."""

    out: Path
    record: GridRecord
    on_event: Callable[[str, str, Any], None]
    active: dict[str, tuple[Any, float]]
    finished: set[str]
    heard: dict[str, float] = field(default_factory=dict)
    warned: set[str] = field(default_factory=set)
    armed: set[str] = field(default_factory=set)
    log_sizes: dict[str, int] = field(default_factory=dict)

    def take(self, kind: str, name: str, payload: Any) -> None:
        """One message from a worker: ``armed``, ``progress``, ``row`` or ``done`` (its report)."""
        self.heard[name] = time.perf_counter()
        self.warned.discard(name)
        if kind == "armed":
            self.armed.add(name)
        elif kind in ("progress", "row"):
            self.on_event(kind, name, payload)
        elif name not in self.finished:  # a report after the driver ended the run itself changes nothing
            self._end(name, payload)

    def _end(self, name: str, payload: dict[str, Any]) -> None:
        self.finished.add(name)
        self.record.update(name, **payload)
        self.on_event(payload["status"], name, payload)

    def end_unreported(self, name: str, error: str, began: float) -> None:
        """End a run whose worker is gone without a report: finished if its run.json says so (the report was lost
        or is late), else failed with ``error``, in run.json too."""
        log = RunLog(self.out / name)
        wall_s = time.perf_counter() - began
        try:  # whatever the folder holds, one unreadable run must not stop the grid
            done = log.phase() == "finished"
            iterations = log.read_info().get("iterations_done") if done else None
        except Exception:
            done = False
        if done:
            payload = {"status": "finished", "error": None, "wall_s": wall_s, "iterations": iterations}
        else:
            log.mark_failed(error)
            payload = {"status": "failed", "error": error, "wall_s": wall_s, "iterations": None}
        self._end(name, payload)

    def watch_silent(self) -> None:
        """Live workers that sent nothing for :data:`SILENT_WARN_S` (since their last message, else their start):
        asked for their stacks and reported once (``on_event("silent", name, {"silent_s", "pid", "stacks"})``,
        ``stacks`` the crash log or None); after :data:`SILENT_STOP_S`, asked again, killed and their runs ended
        (:meth:`end_unreported`), so that a hung worker never keeps the grid from ending. A worker that reported
        and whose process does not exit is killed after :data:`SILENT_STOP_S`, its run left as it reported."""
        now = time.perf_counter()
        for name, (process, began) in list(self.active.items()):
            silent = now - self.heard.get(name, began)
            if silent < SILENT_WARN_S or not process.is_alive():
                continue
            log = crash_log_path(self.out / name)
            if name in self.finished:
                if silent >= SILENT_STOP_S:
                    process.kill()
                    process.join(timeout=WORKER_STOP_S)
                    del self.active[name]
            elif silent >= SILENT_STOP_S:
                ask_for_stacks(process, name in self.armed)
                time.sleep(STACK_WAIT_S)
                process.kill()
                process.join(timeout=WORKER_STOP_S)
                self.end_unreported(name, silent_worker_error(silent, log, self.log_sizes.get(name, 0)), began)
                del self.active[name]
            elif name not in self.warned:
                self.warned.add(name)
                asked = ask_for_stacks(process, name in self.armed)
                self.on_event("silent", name, {"silent_s": silent, "pid": process.pid,
                                               "stacks": str(log) if asked else None})


@contextlib.contextmanager
def _driver_watchdog() -> Iterator[Callable[[], None]]:
    """While inside, if the driver's own loop stops for :data:`DRIVER_SILENT_S` (a hang in the driver, where no
    worker check runs), faulthandler writes every driver thread's stack to stderr, and again each
    :data:`DRIVER_SILENT_S` after. Yields ``tick``, which the loop calls once a pass (it re-arms the timer at
    most every :data:`DRIVER_TICK_S`). Without a stderr that has a file descriptor, ``tick`` does nothing.
    faulthandler has one timer per process, so this replaces any other and cancels it on the way out: ``pemj
    grid`` arms it (``run_grid(driver_watchdog=True)``), the API does not."""
    try:
        stderr = sys.stderr if sys.stderr is not None and sys.stderr.fileno() >= 0 else None
    except (AttributeError, OSError, ValueError):
        stderr = None
    last = [float("-inf")]

    def tick() -> None:
        now = time.monotonic()
        if stderr is not None and now - last[0] >= DRIVER_TICK_S:
            faulthandler.dump_traceback_later(DRIVER_SILENT_S, repeat=True, file=stderr)
            last[0] = now

    try:
        yield tick
    finally:
        if stderr is not None:
            faulthandler.cancel_dump_traceback_later()


def _tar_folder(folder: Path) -> bytes:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz") as archive:
        if folder.is_dir():
            archive.add(folder, arcname=".")
    return buffer.getvalue()


def _untar_folder(data: bytes, folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as archive:
        archive.extractall(folder, filter="data")


def _replace_folder(data: bytes, folder: Path) -> None:
    """Unpack a run-folder archive into ``folder``, replacing what was there in one swap."""
    recover_folder_swap(folder)
    _untar_folder(data, staging_folder(folder))
    swap_in_folder(folder)


def _ray_task(spec: RunSpec, folder_archive: bytes, inputs: dict[str, Any],
              messages: Any, stream_rows: bool = False) -> tuple[dict[str, Any], bytes]:
    """Body of one Ray task: rebuild the folder and the cache locally, run, return the folder.

    ``inputs`` maps cache-relative paths to object-store references of the files' bytes.
    ``messages`` is a ``ray.util.queue.Queue``: the task puts ("started", name, {"pid", "node"}) when it
    begins (the driver's silence check counts from then, not while the task waits for a CPU), ("progress",
    name, iteration) every :data:`PROGRESS_EVERY` iterations and ("checkpoint", name, (iteration, folder
    archive)) after every checkpoint, so the driver's copy of the folder is never more than one checkpoint
    behind and a grid whose driver is killed resumes there.
    """
    import tempfile

    import ray

    from pemj.common.cache import cache_dir

    messages.put(("started", spec.name, {"pid": os.getpid(), "node": socket.gethostname()}))
    cache = cache_dir()
    for name, reference in inputs.items():
        target = cache / name
        if not target.is_file():
            data = ray.get(reference)
            target.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(target, data)
    with tempfile.TemporaryDirectory(prefix="pemj-ray-") as scratch:
        folder = Path(scratch) / "run"
        _untar_folder(folder_archive, folder)
        if not any(folder.iterdir()):
            folder.rmdir()

        def progress(iteration: int, row: dict) -> None:
            if stream_rows:
                messages.put(("row", spec.name, dict(row)))
            if iteration % PROGRESS_EVERY == 0:
                messages.put(("progress", spec.name, iteration))

        def checkpointed(iteration: int) -> None:
            messages.put(("checkpoint", spec.name, (iteration, _tar_folder(folder))))

        result = execute_run(spec, folder, progress, checkpointed)
        return result, _tar_folder(folder)


def run_ray(specs: list[RunSpec], out: Path, inputs: dict[str, Path], record: GridRecord,
            on_event: Callable[[str, str, Any], None], stream_rows: bool = False) -> None:
    """Run the specs as Ray tasks on the cluster joined by :func:`ray_connection`.

    Emits the same events as :func:`run_local`, plus ("checkpoint", name, iteration) each time a
    task's folder, as of its latest checkpoint, has been written into ``out``.
    """
    import ray
    from ray.util.queue import Empty as QueueEmpty, Queue

    messages = Queue()
    shared = {name: ray.put(path.read_bytes()) for name, path in inputs.items()}
    task = ray.remote(num_cpus=1)(_ray_task)
    futures = {}
    for spec in specs:
        archive = _tar_folder(out / spec.folder)
        futures[task.remote(spec, archive, shared, messages, stream_rows)] = spec
        record.update(spec.name, status="running", ran_this_session=True)
        on_event("start", spec.name, None)
    finished: set[str] = set()
    silence = _Silence()

    def drain() -> None:
        while True:
            try:
                kind, name, payload = messages.get_nowait()
            except QueueEmpty:
                return
            if name in finished:
                continue
            silence.heard(name, time.perf_counter())
            if kind == "started":
                silence.where[name] = payload
            elif kind in ("progress", "row"):
                on_event(kind, name, payload)
            else:
                iteration, archive = payload
                _replace_folder(archive, out / name)
                on_event("checkpoint", name, iteration)

    def end(spec: RunSpec, result: dict[str, Any]) -> None:
        finished.add(spec.name)
        record.update(spec.name, **result)
        on_event(result["status"], spec.name, result)

    remaining = list(futures)
    while remaining:
        done, remaining = ray.wait(remaining, num_returns=1, timeout=POLL_SECONDS)
        drain()
        for future in done:
            spec = futures[future]
            try:
                result, archive = ray.get(future)
                _replace_folder(archive, out / spec.folder)
            except Exception as error:  # a task lost with its node is one failed run
                cause = getattr(error, "cause", None) or error
                result = {"status": "failed", "error": f"{type(cause).__name__}: {cause}".splitlines()[0],
                          "wall_s": None, "iterations": None}
            end(spec, result)
        now = time.perf_counter()
        warn, stop = silence.check(now, [futures[future].name for future in remaining])
        for name in warn:
            on_event("silent", name, {"silent_s": silence.silent_s(name, now), "stacks": None,
                                      **silence.where.get(name, {})})
        for future in [future for future in remaining if futures[future].name in stop]:
            spec = futures[future]
            ray.cancel(future, force=True)
            remaining.remove(future)
            error = silent_task_error(silence.silent_s(spec.name, now))
            RunLog(out / spec.folder).mark_failed(error)  # the driver's copy, as of the task's last checkpoint
            end(spec, {"status": "failed", "error": error, "wall_s": None, "iterations": None})
    messages.shutdown(force=True)


@dataclass
class _Silence:
    """Which of a Ray grid's started tasks have been quiet too long (:data:`SILENT_WARN_S`: warned once per
    silence; :data:`SILENT_STOP_S`: stopped). A task counts from its first message ("started"), so one queued for a
    CPU on a busy cluster is never taken for a hung one. ``where``: each task's pid and node, from that message."""

    last: dict[str, float] = field(default_factory=dict)
    warned: set[str] = field(default_factory=set)
    where: dict[str, dict[str, Any]] = field(default_factory=dict)

    def heard(self, name: str, now: float) -> None:
        self.last[name] = now
        self.warned.discard(name)

    def silent_s(self, name: str, now: float) -> float:
        return now - self.last.get(name, now)

    def check(self, now: float, running: Iterable[str]) -> tuple[list[str], list[str]]:
        """Of the ``running`` runs, those to report as silent now and those to stop as hung."""
        warn, stop = [], []
        for name in running:
            if name not in self.last:
                continue
            silent = now - self.last[name]
            if silent >= SILENT_STOP_S:
                stop.append(name)
            elif silent >= SILENT_WARN_S and name not in self.warned:
                self.warned.add(name)
                warn.append(name)
        return warn, stop


def silent_task_error(silent_s: float) -> str:
    """The one-line error of a Ray task cancelled after :data:`SILENT_STOP_S` without a message."""
    return (f"Ray task sent no progress for {silent_s / 60.0:.1f} min and was cancelled as hung; the same command "
            "resumes the run from its last checkpoint")


@contextlib.contextmanager
def ray_connection(address: str | None) -> Iterator[None]:
    """Join the Ray cluster at ``address`` for the duration (None: start a Ray on this machine).

    An address that is neither ``auto`` nor reachable within :data:`RAY_CONNECT_TIMEOUT_S` is a
    one-line error at once, instead of Ray's minutes of retries. Leaves an already initialised Ray
    (a test's, a notebook's) as it is.
    """
    try:
        import ray
    except ImportError:
        raise PemjError("the ray backend needs Ray: pip install 'pemj[ray]'") from None
    if ray.is_initialized():
        yield
        return
    if address not in (None, "auto"):
        _probe_ray_address(address)
    try:
        ray.init(address=address, include_dashboard=False, logging_level="ERROR", log_to_driver=False,
                 runtime_env={"env_vars": numerics.worker_environment()})
    except Exception as error:
        message = f"{type(error).__name__}: {error}".splitlines()[0]
        token = (" (Ray's token authentication: generate the token once with 'ray get-auth-token --generate' and "
                 "give every node and this driver the same one)") if "token" in message.lower() else ""
        raise PemjError(f"cannot join the Ray cluster at {address or 'a new local Ray'} ({message}){token}; "
                        f"start it with 'ray start --head' (after 'ray get-auth-token --generate' on Ray with token "
                        f"authentication) or fix --address") from None
    try:
        yield
    finally:
        ray.shutdown()


def _probe_ray_address(address: str) -> None:
    """Fail fast when nothing listens at ``HOST:PORT`` or ``ray://HOST:PORT``."""
    host_port = address.removeprefix("ray://")
    host, _, port = host_port.rpartition(":")
    if not host or not port.isdigit():
        raise PemjError(f"--address must be HOST:PORT, ray://HOST:PORT or auto, not {address!r}")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=RAY_CONNECT_TIMEOUT_S).close()
    except OSError as error:
        raise PemjError(f"nothing answers at {address} ({error.strerror or error}); start the cluster with "
                        f"'ray start --head' on its head node (on Ray with token authentication, after 'ray "
                        f"get-auth-token --generate', the token copied to every node), or fix --address") from None


def _flat_settings(resolved: dict[str, Any]) -> dict[str, Any]:
    """``{"section.key": value}`` of a resolved config, without ``run.seed`` (the one key a grid varies), with
    ``cae.device: auto`` resolved to the device it means on this machine (``cpu`` here, a run.json's
    ``cae.encode_device``), so that ``auto`` and a legacy ``cpu`` agree where they run the same."""
    settings = {f"{section}.{key}": value for section, values in resolved.items() for key, value in values.items()
                if (section, key) != ("run", "seed")}
    if settings.get("cae.device") == "auto":
        from pemj.learning.cae import resolve_device

        settings["cae.device"] = resolve_device("auto").type
    return settings


def check_coherent(specs: list[RunSpec], out: Path) -> None:
    """Refuse a grid whose resolved config differs, in anything but the seed, from a run already in ``out``: a run
    it would start, from a run of the same experiment there (finished or partial), and a run it would resume or
    skip, from that run's own. Otherwise a grid begun before a new config key existed, continued by a pemj whose
    default for it differs, would mix two kinds of runs silently; and one given other settings for runs that are
    there (``--iterations 100`` on runs of 60) would skip or resume them as they were and say the new settings ran."""
    existing: dict[str, tuple[str, dict[str, Any]]] = {}
    known: dict[str, dict[str, Any]] = {}
    for spec in specs:
        log = RunLog(out / spec.folder)
        if log.phase() == "new":
            continue
        config = config_from_dict(log.read_config(), str(out / spec.folder / "config.yaml"))
        settings = _flat_settings(config_to_dict(config))
        existing.setdefault(spec.experiment, (spec.folder, settings))
        known[spec.name] = settings
    for spec in specs:
        if spec.experiment in existing and spec.name not in known:
            folder, before = existing[spec.experiment]
            _refuse_other_settings(out, spec, before, f"{out / spec.folder} would not match {out / folder}, which "
                                                      "ran with other settings")
    for spec in specs:
        if spec.name in known:
            _refuse_other_settings(out, spec, known[spec.name],
                                   f"{out / spec.folder} ran with other settings than this grid's")


def _refuse_other_settings(out: Path, spec: RunSpec, before: dict[str, Any], what: str) -> None:
    """A one-line PemjError (``what``, the first three settings that differ and the ``--set`` that continues the
    grid as it began) if ``spec``'s settings differ from ``before``."""
    now = _flat_settings(spec.resolved)
    changed = sorted(key for key in set(before) | set(now) if before.get(key) != now.get(key))
    if changed:
        shown = ", ".join(f"{key}={before.get(key)!r} there, {now.get(key)!r} now" for key in changed[:3])
        fix = " ".join(f"--set {key}={_yaml_value(before.get(key))}" for key in changed[:3])
        raise PemjError(f"{what} ({shown}{', ...' if len(changed) > 3 else ''}); add {fix} to continue the grid as "
                        "it began, or pass another --out")


def _yaml_value(value: Any) -> str:
    """``value`` as ``--set`` takes it (YAML: false, 0.5, [32, 320])."""
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()


def run_grid(specs: list[RunSpec], out: str | Path, workers: int | None = None, backend: str = "local",
             address: str | None = None, on_event: Callable[[str, str, Any], None] | None = None,
             stream_rows: bool = False, driver_watchdog: bool = False) -> dict[str, Any]:
    """Run every spec not yet finished; returns grid.json's content.

    ``on_event(kind, run_name, payload)`` hears ``preparing`` (run_name: the preparation stage, before any run),
    ``start``, ``progress`` (the iteration, every
    :data:`PROGRESS_EVERY`), ``checkpoint`` (Ray), ``finished``, ``failed``, ``busy``, ``skipped`` and ``silent`` (a
    local worker alive but quiet for :data:`SILENT_WARN_S`; payload ``{"silent_s", "pid", "stacks"}``); with
    ``stream_rows``, also ``row`` after every iteration of every run, its payload the metrics row (a dict: the
    columns of metrics.csv, ``goal_error`` None on a random command), for a logger such as
    ``wandb.log(row, step=row["iteration"])``.

    ``driver_watchdog`` (local backend; ``pemj grid`` sets it): if the driver's own loop stops for
    :data:`DRIVER_SILENT_S`, its stacks go to stderr (:func:`_driver_watchdog`: it takes faulthandler's one timer).

    Bad arguments, a run this machine cannot do (:func:`pemj.experiment.loop.check_requirements`: ``cae.device``
    cuda without a GPU, ``run.tensorboard`` without the package) and an unreachable Ray cluster fail
    before anything is written. With ``run.tensorboard``, each run writes its events into its own folder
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
    if todo:
        from pemj.experiment.loop import check_requirements

        from pemj.experiment.preparation import check_inputs

        for spec in todo:
            check_requirements(spec.config())
            check_inputs(spec.config())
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
