"""The local backend: one ``spawn`` process per run, at most ``--workers`` at a time, each reporting through its
own pipe; a run that crashes, even its whole process, is reported and the others go on.
"""

from __future__ import annotations

import contextlib
import faulthandler
import multiprocessing
import multiprocessing.connection
import os
import pickle
import signal
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from pemj.common.errors import Terminated
from pemj.experiment.grid import runs as grid_runs
from pemj.experiment.grid.plan import RunSpec
from pemj.experiment.grid.records import GridRecord
from pemj.experiment.grid.runs import (
    _file_size,
    ask_for_stacks,
    crash_log,
    crash_log_path,
    execute_run,
    silent_worker_error,
    watch_driver,
    worker_exit_error,
)
from pemj.experiment.runlog import RunLog


def _local_worker(spec: RunSpec, folder: str, channel: Any, stream_rows: bool = False) -> None:
    """Body of one local worker process: runs the spec and reports through ``channel``, the sending end of its
    own pipe to the driver (:class:`_Mailbox`, :func:`send_message`), with ``stream_rows`` every metrics row too.
    If the driver is gone (the pipe is broken), the run stops at the end of its iteration, interrupted
    (:data:`pemj.experiment.grid.runs.DRIVER_GONE`)."""

    driver_gone = threading.Event()

    def progress(iteration: int, row: dict) -> None:
        if driver_gone.is_set():  # noticed within grid_runs.DRIVER_WATCH_S, whatever the iteration's length
            raise Terminated(grid_runs.DRIVER_GONE)
        if stream_rows:
            send_message(channel, ("row", spec.name, dict(row)))
        if iteration % grid_runs.PROGRESS_EVERY == 0:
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
            for message in mailbox.receive(grid_runs.POLL_SECONDS):
                keep_report(*message)
        for name, (process, _) in active.items():
            if process.is_alive():
                process.kill()
            process.join(timeout=5)
            for message in mailbox.drain(name, grid_runs.DRAIN_S):  # what it sent as it ended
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
            for message in mailbox.receive(grid_runs.POLL_SECONDS):
                runs.take(*message)
            for name, (process, began) in list(active.items()):
                if process.is_alive():
                    continue
                process.join()
                for message in mailbox.drain(name, grid_runs.DRAIN_S):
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
    (:data:`pemj.experiment.grid.runs.DRIVER_GONE`) if no one reads the pipe any more. Blocks while the pipe is full (64
    KiB on Linux: the
    driver reads it within :data:`pemj.experiment.grid.runs.POLL_SECONDS` unless it is busy, or a slow listener holds
    it)."""
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    frame = memoryview(_FRAME.pack(len(data)) + data)
    try:
        while frame:
            frame = frame[os.write(channel.fileno(), frame):]
    except OSError as error:  # BrokenPipeError: the driver's end is closed, the driver gone
        raise Terminated(grid_runs.DRIVER_GONE) from error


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
        """Live workers that sent nothing for :data:`pemj.experiment.grid.runs.SILENT_WARN_S` (since their last message,
        else their start):
        asked for their stacks and reported once (``on_event("silent", name, {"silent_s", "pid", "stacks"})``,
        ``stacks`` the crash log or None); after :data:`pemj.experiment.grid.runs.SILENT_STOP_S`, asked again, killed
        and their runs ended
        (:meth:`end_unreported`), so that a hung worker never keeps the grid from ending. A worker that reported
        and whose process does not exit is killed after :data:`pemj.experiment.grid.runs.SILENT_STOP_S`, its run left as
        it reported."""
        now = time.perf_counter()
        for name, (process, began) in list(self.active.items()):
            silent = now - self.heard.get(name, began)
            if silent < grid_runs.SILENT_WARN_S or not process.is_alive():
                continue
            log = crash_log_path(self.out / name)
            if name in self.finished:
                if silent >= grid_runs.SILENT_STOP_S:
                    process.kill()
                    process.join(timeout=WORKER_STOP_S)
                    del self.active[name]
            elif silent >= grid_runs.SILENT_STOP_S:
                ask_for_stacks(process, name in self.armed)
                time.sleep(grid_runs.STACK_WAIT_S)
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
    """While inside, if the driver's own loop stops for :data:`pemj.experiment.grid.runs.DRIVER_SILENT_S` (a hang in the
    driver, where no
    worker check runs), faulthandler writes every driver thread's stack to stderr, and again each
    :data:`pemj.experiment.grid.runs.DRIVER_SILENT_S` after. Yields ``tick``, which the loop calls once a pass (it
    re-arms the timer at
    most every :data:`pemj.experiment.grid.runs.DRIVER_TICK_S`). Without a stderr that has a file descriptor, ``tick``
    does nothing.
    faulthandler has one timer per process, so this replaces any other and cancels it on the way out: ``pemj
    grid`` arms it (``run_grid(driver_watchdog=True)``), the API does not."""
    try:
        stderr = sys.stderr if sys.stderr is not None and sys.stderr.fileno() >= 0 else None
    except (AttributeError, OSError, ValueError):
        stderr = None
    last = [float("-inf")]

    def tick() -> None:
        now = time.monotonic()
        if stderr is not None and now - last[0] >= grid_runs.DRIVER_TICK_S:
            faulthandler.dump_traceback_later(grid_runs.DRIVER_SILENT_S, repeat=True, file=stderr)
            last[0] = now

    try:
        yield tick
    finally:
        if stderr is not None:
            faulthandler.cancel_dump_traceback_later()
