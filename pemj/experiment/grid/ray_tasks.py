"""The Ray backend: the same runs as Ray tasks, each given its run folder as it stands and the inputs through
the object store, sending its progress and its folder back after each checkpoint.
"""

from __future__ import annotations

import contextlib
import io
import os
import socket
import tarfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

from pemj.common import numerics
from pemj.common.errors import PemjError
from pemj.common.files import (
    atomic_write_bytes,
    recover_folder_swap,
    staging_folder,
    swap_in_folder,
)
from pemj.experiment.grid import runs as grid_runs
from pemj.experiment.grid.plan import RunSpec
from pemj.experiment.grid.records import GridRecord
from pemj.experiment.grid.runs import execute_run
from pemj.experiment.runlog import RunLog

RAY_CONNECT_TIMEOUT_S = 5.0
"""How long ``--address`` may take to accept a TCP connection before the grid gives up."""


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
    name, iteration) every :data:`pemj.experiment.grid.runs.PROGRESS_EVERY` iterations and ("checkpoint", name,
    (iteration, folder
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
            if iteration % grid_runs.PROGRESS_EVERY == 0:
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
    from ray.util.queue import Empty as QueueEmpty
    from ray.util.queue import Queue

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
        done, remaining = ray.wait(remaining, num_returns=1, timeout=grid_runs.POLL_SECONDS)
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
    """Which of a Ray grid's started tasks have been quiet too long (:data:`pemj.experiment.grid.runs.SILENT_WARN_S`:
    warned once per
    silence; :data:`pemj.experiment.grid.runs.SILENT_STOP_S`: stopped). A task counts from its first message
    ("started"), so one queued for a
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
            if silent >= grid_runs.SILENT_STOP_S:
                stop.append(name)
            elif silent >= grid_runs.SILENT_WARN_S and name not in self.warned:
                self.warned.add(name)
                warn.append(name)
        return warn, stop


def silent_task_error(silent_s: float) -> str:
    """The one-line error of a Ray task cancelled after :data:`pemj.experiment.grid.runs.SILENT_STOP_S` without a
    message."""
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
