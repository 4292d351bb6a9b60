"""The run folder: a run that describes itself, its metrics, and its checkpoints.

Layout of ``RUN_DIR``::

    config.yaml      the fully resolved configuration (every key, defaults included)
    run.json         command, seed, versions, GL backend, status, iterations done, timings
    metrics.csv      one row per iteration (columns: :func:`metric_columns` of the run's goals)
    checkpoint.npz   the state of every component at the last checkpoint: arrays, and the tree that holds
                     them as JSON (never a pickle: loading a checkpoint cannot run code)
    goals.npz        goal codes and I(goal) at each checkpoint, for the exploration map
    video.npz        camera frames kept for the GIF, with their iterations
    figures/         made by ``pemj plot RUN_DIR`` from the files above

Floats in metrics.csv are written with ``repr`` (shortest round-trip), so the same run
gives the same bytes. Every file except metrics.csv is written atomically (temporary file,
then rename). metrics.csv is appended and flushed at each checkpoint; on resume it is cut
back to the rows the checkpoint covers, so a resumed run ends with exactly the rows of an
uninterrupted one.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import gzip
import hashlib
import io
import json
import os
import platform
import shlex
import sys
import time
import zipfile
import zlib
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from pemj.common.files import atomic_write_bytes, atomic_write_text, naming
from pemj.common.errors import PemjError

GANTRY_AXES = ("x", "y")
"""The gantry's actuator names, and those of every run from before the bodies (run.json without ``motor_names``)."""

MEMORY_FAR_SPACE = "look_mm"
"""run.json's ``memory_far_space``: its ``memory_far_share`` is measured between look points on the desk (mm). Runs
without it measured it between commands (motor units × sim.motor_range_mm: the desk's mm on the gantry only)."""


def _base_columns(axes: tuple[str, ...] = GANTRY_AXES) -> tuple[str, ...]:
    """The columns every metrics.csv starts with, for a body whose actuators are ``axes``."""
    return (
        "iteration",
        "forward_mse",            # test-set MSE of F before this iteration's training (AC §8.2)
        "inverse_mse",            # test-set MSE of I, likewise
        "goal",                   # selected goal index 0..grid²−1
        "goal_error",             # ‖goal − F(I(goal))‖, empty on random-command iterations
        "random_command",         # 1 if the greedy random command replaced I(goal) + noise
        "sigma",                  # exploration σ in force, normalised motor units
        "mse_slope",              # slope of the MSE buffer (general level)
        "mse_updated",            # 1 if the MSE buffer was updated this iteration
        "buffer_size",            # goal-buffer size B
        "amplitude_mm",           # distance between this command and the previous one, × motor_range_mm
        "path_mm",                # path length of the point the camera looks at in this move, mm
        *(f"command_{a}" for a in axes),    # executed command, normalised [0, 1]
        *(f"intended_{a}" for a in axes),   # I(goal) clamped, before noise, normalised
        *(f"position_{a}" for a in axes),   # measured joint position at the end of the move, normalised
        "settled",                # 1 if the move settled before its time-out
        "samples",                # samples recorded along the move
        "memory_size",            # episodic memory fill
        "valence_system",         # tanh(−mse_slope / scale): > 0 while the MSE falls
        "valence_goal",           # valence of the selected goal's error trend
    )


BASE_COLUMNS: tuple[str, ...] = _base_columns()
"""The columns every gantry metrics.csv starts with; then ``slope_goal_g`` and ``buffer_goal_g`` for each of the
run's goals (:func:`metric_columns`), then :data:`SCALED_COLUMNS`, then :data:`VIEW_COLUMNS`."""
SCALED_COLUMNS: tuple[str, ...] = (
    "mse_slope_scaled",       # mse_slope in the threshold units in force (absolute: = mse_slope)
    "goal_slope_scaled",      # the selected goal's slope in those units (absolute: = its slope_goal_g)
)
"""Added with monitor.threshold_units, last so that older files are a prefix."""
VIEW_COLUMNS: tuple[str, ...] = (
    "look_x_mm", "look_y_mm",  # where the camera looks at the end of the move, mm on the desk plane
    "heading_deg",             # the camera's heading then, degrees (0 on the gantry)
)
"""Added with the bodies (docs/bodies.md), last so that older files are a prefix."""
DEFAULT_GOALS = 9
"""Goals of the paper's 3 × 3 SOM (``goals.grid`` = 3)."""


def desk_points(metrics: Mapping[str, Any], motor_range_mm: float) -> tuple[Any, Any]:
    """Where the camera looked at the end of each move, in units of ``motor_range_mm`` on the desk (arrays of a
    :meth:`RunLog.read_metrics`, or one row's numbers): ``look_x_mm``/``look_y_mm`` / ``motor_range_mm``, on the
    gantry exactly its ``position_x``/``position_y``, which runs from before the bodies hold instead."""
    if metrics.get("look_x_mm") is not None:
        return metrics["look_x_mm"] / motor_range_mm, metrics["look_y_mm"] / motor_range_mm
    return metrics.get("position_x"), metrics.get("position_y")


def metric_columns(n_goals: int = DEFAULT_GOALS, legacy: bool = False, axes: tuple[str, ...] = GANTRY_AXES,
                   views: bool = True) -> tuple[str, ...]:
    """metrics.csv's columns for a run with ``n_goals`` goals (``goals.grid``²) on a body whose actuators are
    ``axes``; ``legacy``: without :data:`SCALED_COLUMNS`, as files from before threshold units; ``views``: with
    :data:`VIEW_COLUMNS` (every file since the bodies)."""
    per_goal = (*(f"slope_goal_{g}" for g in range(n_goals)), *(f"buffer_goal_{g}" for g in range(n_goals)))
    return (*_base_columns(tuple(axes)), *per_goal, *(() if legacy else SCALED_COLUMNS),
            *(VIEW_COLUMNS if views and not legacy else ()))


@dataclass(frozen=True)
class HeaderShape:
    """What a metrics.csv header says: the goals, whether it is legacy (no scaled slopes), the body's actuator
    names, and whether it has the view columns."""

    n_goals: int
    legacy: bool
    axes: tuple[str, ...]
    views: bool


def parse_header(header: tuple[str, ...]) -> HeaderShape | None:
    """The :class:`HeaderShape` of a metrics.csv header that :func:`metric_columns` makes; None otherwise."""
    axes = tuple(name.removeprefix("command_") for name in header if name.startswith("command_"))
    if not axes:
        return None
    per_goal = len(header) - len(_base_columns(axes))
    for legacy, views in ((False, True), (False, False), (True, False)):
        extra = (0 if legacy else len(SCALED_COLUMNS)) + (len(VIEW_COLUMNS) if views else 0)
        n = (per_goal - extra) // 2
        if n >= 1 and header == metric_columns(n, legacy, axes, views):
            return HeaderShape(n, legacy, axes, views)
    return None


METRIC_COLUMNS: tuple[str, ...] = metric_columns()
"""The columns of a run with the default 3 × 3 goals."""
LEGACY_METRIC_COLUMNS: tuple[str, ...] = metric_columns(legacy=True)
"""The columns of metrics.csv before threshold units (default goals). Such runs ran in absolute units,
so their scaled slopes are the raw ones: :meth:`RunLog.read_metrics` derives them, and a resumed run
keeps writing the columns its file has."""

CONFIG_FILE = "config.yaml"
RUN_FILE = "run.json"
METRICS_FILE = "metrics.csv"
METRICS_GZ_FILE = "metrics.csv.gz"
"""A finished run's metrics, gzip-compressed (``pemj grid --compress``); read like metrics.csv."""
CHECKPOINT_FILE = "checkpoint.npz"
LEGACY_CHECKPOINT_FILE = "checkpoint.pkl"
"""Checkpoints before format 2 were pickles; pemj refuses to load them (unpickling can run code)."""
GOALS_FILE = "goals.npz"
VIDEO_FILE = "video.npz"
CHECKPOINT_FORMAT = 2


def _format(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return "1" if value else "0"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return repr(float(value))


def command_line() -> str:
    """The command that started this process, as a user would type it (``pemj …`` for the CLI)."""
    if Path(sys.argv[0]).name in ("pemj", "__main__.py"):
        return shlex.join(["pemj", *sys.argv[1:]])
    return shlex.join(sys.argv)


def versions() -> dict[str, str]:
    """Versions of Python and the libraries whose numbers can change a run's results."""
    import importlib.metadata as metadata

    found = {"python": platform.python_version(), "platform": platform.platform()}
    for package in ("pemj", "mujoco", "numpy", "torch", "minisom"):
        try:
            found[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            found[package] = "not installed"
    return found


_TREE_KEY = "__tree__"
"""The npz member that holds a checkpoint's tree (JSON); every other member is one of its arrays."""


def _encode(value: Any, arrays: dict[str, np.ndarray]) -> Any:
    """A JSON-able tree for ``value``; arrays go into ``arrays`` under keys the tree names."""
    if isinstance(value, np.ndarray):
        key = f"a{len(arrays)}"
        arrays[key] = value
        return {"__array__": key}
    if type(value).__module__.startswith("torch") and hasattr(value, "numpy"):
        key = f"a{len(arrays)}"
        arrays[key] = value.detach().cpu().numpy()
        return {"__tensor__": key}
    if isinstance(value, np.generic):
        return {"__scalar__": value.dtype.str, "value": value.item()}
    if isinstance(value, dict):
        if all(isinstance(key, str) and not key.startswith("__") for key in value):
            return {key: _encode(item, arrays) for key, item in value.items()}
        return {"__pairs__": [[_encode(key, arrays), _encode(item, arrays)] for key, item in value.items()]}
    if isinstance(value, tuple):
        return {"__tuple__": [_encode(item, arrays) for item in value]}
    if isinstance(value, list):
        return [_encode(item, arrays) for item in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"cannot checkpoint a {type(value).__name__}")


def _decode(tree: Any, arrays: Mapping[str, np.ndarray]) -> Any:
    """The inverse of :func:`_encode`."""
    if isinstance(tree, list):
        return [_decode(item, arrays) for item in tree]
    if not isinstance(tree, dict):
        return tree
    if "__array__" in tree:
        return arrays[tree["__array__"]]
    if "__tensor__" in tree:
        import torch

        return torch.from_numpy(np.array(arrays[tree["__tensor__"]]))
    if "__scalar__" in tree:
        return np.dtype(tree["__scalar__"]).type(tree["value"])
    if "__pairs__" in tree:
        return {_decode(key, arrays): _decode(item, arrays) for key, item in tree["__pairs__"]}
    if "__tuple__" in tree:
        return tuple(_decode(item, arrays) for item in tree["__tuple__"])
    return {key: _decode(item, arrays) for key, item in tree.items()}


LOCK_FILE = ".lock"
"""Present while a process writes the run folder: JSON with its pid, host and start time."""


class Locked(PemjError):
    """:meth:`RunLock.acquire` found the folder held by a live writer (the folder is not this process's)."""


class RunLock:
    """One writer per run folder: an exclusive ``flock`` on :data:`LOCK_FILE`, held while the folder is written.

    The kernel releases the lock when its holder dies (killed with SIGKILL, or its machine restarted), so a
    leftover file of a dead run never blocks, and :meth:`holder` tells a live writer from a dead one exactly:
    there is no window in which a freshly created, still-empty file reads as stale, and no two processes
    can clear a stale lock and both take it. The file's content (pid, host, since) is only for messages.
    On release the holder removes the file while it still holds the lock; a taker that locked a file
    removed meanwhile notices (the path names another file) and tries again.
    """

    ATTEMPTS = 5
    """Tries of :meth:`acquire` against a lock that :meth:`holder` of another process probes just then."""
    RETRY_S = 0.02

    def __init__(self, folder: Path, name: str = LOCK_FILE, holder_is: str = "another pemj process") -> None:
        self.path = Path(folder) / name
        self.holder_is = holder_is
        self.held = False
        self._fd: int | None = None

    def _content(self) -> dict[str, Any]:
        try:
            return json.loads(self.path.read_text() or "{}")
        except (OSError, ValueError):
            return {}

    def holder(self) -> dict[str, Any] | None:
        """The lock's content plus ``alive`` (True while a process holds it); None when nobody holds it."""
        if self.held:
            return {**self._content(), "alive": True}
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except FileNotFoundError:
            return None
        except OSError:
            return {"pid": None, "host": None, "alive": None}
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return {**self._content(), "alive": True}
        finally:
            os.close(fd)
        return None

    def acquire(self) -> None:
        """Take the lock; a one-line :class:`PemjError` if a live writer holds it."""
        for attempt in range(self.ATTEMPTS):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_RDWR, 0o644)
            except PermissionError:
                raise PemjError(f"{self.path.parent} is not writable, so no run can be written there; "
                                "choose another --out or make it writable") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                if attempt + 1 < self.ATTEMPTS:
                    time.sleep(self.RETRY_S)
                    continue
                holder = self._content()
                raise Locked(f"{self.path.parent} is being written by {self.holder_is} (pid "
                             f"{holder.get('pid')} on {holder.get('host', 'this machine')}, since "
                             f"{holder.get('since')}); wait for it to end") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the holder before us removed the file while we waited to lock it
                os.close(fd)
                continue
            os.ftruncate(fd, 0)
            os.write(fd, json.dumps({"pid": os.getpid(), "host": platform.node(),
                                     "since": datetime.now(timezone.utc).isoformat(timespec="seconds")}).encode())
            self._fd, self.held = fd, True
            return
        raise PemjError(f"cannot take the lock {self.path}; other processes keep replacing it")

    def release(self) -> None:
        if self.held and self._fd is not None:
            self.path.unlink(missing_ok=True)
            os.close(self._fd)
            self._fd, self.held = None, False

    def __enter__(self) -> "RunLock":
        self.acquire()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.release()


class RunLog:
    """Writes and reads one run folder."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self._metrics_handle: io.TextIOWrapper | None = None
        self._writer: Any = None
        self._columns: tuple[str, ...] = METRIC_COLUMNS

    # --- creation and description ---------------------------------------------------------

    def create(self, resolved_config: Mapping[str, Any], info: Mapping[str, Any]) -> None:
        """Start a new run folder; refuses a folder that already holds a run."""
        if (self.folder / RUN_FILE).exists():
            raise PemjError(f"{self.folder} already holds a run; resume it with "
                            f"'pemj run --resume {self.folder}' or choose another --out")
        self.folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.folder / CONFIG_FILE, yaml.safe_dump(dict(resolved_config), sort_keys=False))
        description = {
            "status": "running",
            "iterations_done": 0,
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "command": command_line(),
            "versions": versions(),
            **info,
        }
        self.write_info(description)
        with open(self.folder / METRICS_FILE, "w", newline="") as handle:
            csv.writer(handle, lineterminator="\n").writerow(self._columns_of(resolved_config, description))

    @staticmethod
    def _columns_of(resolved_config: Mapping[str, Any], info: Mapping[str, Any]) -> tuple[str, ...]:
        """metrics.csv's columns for a resolved config and its run.json: one slope and one buffer column per goal,
        one command, intended and position column per actuator (run.json's ``motor_names``; the gantry's x, y
        for runs from before the bodies)."""
        grid = int((resolved_config.get("goals") or {}).get("grid", 3))
        return metric_columns(grid * grid, axes=tuple(info.get("motor_names") or GANTRY_AXES))

    def read_info(self) -> dict[str, Any]:
        path = self.folder / RUN_FILE
        if not path.is_file():
            if self.folder.is_dir() and (self.folder / LOCK_FILE).exists():
                raise PemjError(f"{self.folder} holds no run yet: its run was stopped while it prepared, before its "
                                f"first iteration; run the command that started it again (the same --out) to start "
                                "it from iteration 0")
            raise PemjError(f"{self.folder} is not a pemj run folder (no {RUN_FILE}); "
                            f"pass a folder made by 'pemj run'")
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError:
            raise PemjError(f"{path} is corrupt (not JSON); the run cannot be read") from None

    def write_info(self, info: Mapping[str, Any]) -> None:
        atomic_write_text(self.folder / RUN_FILE, json.dumps(dict(info), indent=2, sort_keys=False) + "\n")

    def update_info(self, **changes: Any) -> dict[str, Any]:
        info = self.read_info()
        info.update(changes)
        self.write_info(info)
        return info

    def read_config(self) -> dict[str, Any]:
        path = self.folder / CONFIG_FILE
        if not path.is_file():
            raise PemjError(f"{self.folder} has no {CONFIG_FILE}; it is not a complete pemj run folder")
        try:
            data = yaml.safe_load(path.read_text())
        except (yaml.YAMLError, UnicodeDecodeError):
            raise PemjError(f"{path} is damaged (not YAML); the run cannot be resumed, start it again") from None
        if not isinstance(data, dict) or not data:
            raise PemjError(f"{path} is damaged (empty or not a mapping); the run cannot be resumed, start it again")
        return data

    def phase(self) -> str:
        """Where the run stands, for a scheduler: ``new`` (no run.json yet), ``finished``, ``failed``, or
        ``partial`` (killed, interrupted or still running, or run.json unreadable: resume it)."""
        if not (self.folder / RUN_FILE).is_file():
            return "new"
        try:
            status = self.read_info().get("status")
        except PemjError:
            return "partial"
        if status == "finished" and (self.folder / CONFIG_FILE).is_file():
            return "finished"
        return "failed" if status == "failed" else "partial"

    def mark_failed(self, error: str) -> None:
        """Record in run.json that the run failed with ``error`` (one line); a folder whose run.json is
        missing or unreadable is left as it is."""
        try:
            self.update_info(status="failed", error=error)
        except PemjError:
            pass

    def state(self) -> str:
        """What the folder's run is doing now, as one phrase: run.json's status, checked against the
        lock, so that a run killed without a chance to say so (SIGKILL, a lost machine) reads as dead."""
        info = self.read_info()
        status = info.get("status", "unknown")
        done = info.get("iterations_done", 0)
        if status != "running":
            error = f": {info['error']}" if info.get("error") else ""
            return f"{status} ({done} iterations{error})"
        holder = RunLock(self.folder).holder()
        if holder is not None and holder["alive"]:
            return f"running (pid {holder.get('pid')}, last checkpoint at iteration {done})"
        if holder is not None and holder["alive"] is None:
            return f"running on host {holder.get('host')} (pid {holder.get('pid')}; cannot be checked from here)"
        return (f"dead: its process ended without finishing (last checkpoint at iteration {done}); "
                f"continue it with 'pemj run --resume {self.folder}'")

    # --- metrics ------------------------------------------------------------------------

    def open_metrics(self, keep_rows: int) -> None:
        """Open metrics.csv for appending after cutting it back to its header + ``keep_rows`` rows."""
        path = self.folder / METRICS_FILE
        lines = path.read_text().splitlines(keepends=True) if path.exists() else []
        lines = [line for line in lines if line.endswith("\n")]
        if not lines and keep_rows == 0:  # nothing to keep: a run restarting from scratch (e.g. a copied folder)
            lines = [",".join(self._columns_of(self.read_config(), self.read_info())) + "\n"]
        header = tuple(lines[0].rstrip("\n").split(",")) if lines else ()
        if parse_header(header) is None:
            raise PemjError(f"{path} is missing or has other columns; the run folder is damaged")
        self._columns = header
        if len(lines) - 1 < keep_rows:
            raise PemjError(f"{path} holds {len(lines) - 1} rows but the checkpoint needs {keep_rows}; "
                            f"the run folder is damaged")
        atomic_write_text(path, "".join(lines[: keep_rows + 1]))
        self._metrics_handle = open(path, "a", newline="")
        self._writer = csv.writer(self._metrics_handle, lineterminator="\n")

    def append_metrics(self, row: Mapping[str, Any]) -> None:
        try:
            self._writer.writerow([_format(row.get(column)) for column in self._columns])
        except OSError as error:
            raise naming(error, self.folder / METRICS_FILE) from None

    def flush_metrics(self) -> None:
        if self._metrics_handle is not None:
            try:
                self._metrics_handle.flush()
                os.fsync(self._metrics_handle.fileno())
            except OSError as error:
                raise naming(error, self.folder / METRICS_FILE) from None

    def close(self) -> None:
        if self._metrics_handle is not None:
            self._metrics_handle.close()
            self._metrics_handle = None

    def metrics_path(self) -> Path:
        """metrics.csv, or metrics.csv.gz when only the compressed file is there."""
        path = self.folder / METRICS_FILE
        if not path.is_file() and (self.folder / METRICS_GZ_FILE).is_file():
            return self.folder / METRICS_GZ_FILE
        return path

    def metrics_rows(self) -> tuple[Path, list[list[str]]]:
        """(the file, its rows as text cells, the header first) of :meth:`metrics_path`; a one-line
        :class:`PemjError` when it is missing or unreadable."""
        path = self.metrics_path()
        if not path.is_file():
            raise PemjError(f"{path} does not exist; run 'pemj run' first")
        opener = gzip.open if path.suffix == ".gz" else open
        try:
            with opener(path, "rt", newline="") as handle:
                return path, list(csv.reader(handle))
        except (OSError, EOFError, UnicodeDecodeError) as error:
            raise PemjError(f"{path} cannot be read ({type(error).__name__}); it is damaged") from None

    def read_metrics(self) -> dict[str, np.ndarray]:
        """metrics.csv as columns of float64 (empty cells are NaN), one column per :func:`metric_columns` name.

        A file with :data:`LEGACY_METRIC_COLUMNS` (absolute units) gets its scaled slopes from the
        raw ones: ``mse_slope_scaled`` = ``mse_slope``, ``goal_slope_scaled`` = the row's goal's slope.
        """
        path, rows = self.metrics_rows()
        header = tuple(rows[0]) if rows else ()
        shape = parse_header(header)
        if shape is None:
            raise PemjError(f"{path} has unexpected columns; it was not written by this pemj version")
        n_goals, legacy = shape.n_goals, shape.legacy
        body_rows = rows[1:]
        if body_rows and len(body_rows[-1]) != len(header):  # a row being written (a live or killed run)
            body_rows = body_rows[:-1]
        try:
            body = [[float(cell) if cell else np.nan for cell in row] for row in body_rows]
        except ValueError:
            raise PemjError(f"{path} holds a value that is not a number; the file is damaged") from None
        if any(len(row) != len(header) for row in body):
            raise PemjError(f"{path} has rows of the wrong length; the file is damaged")
        table = np.array(body, dtype=np.float64).reshape(len(body), len(header))
        metrics = {column: table[:, i] for i, column in enumerate(header)}
        if legacy:
            metrics["mse_slope_scaled"] = metrics["mse_slope"].copy()
            per_goal = np.stack([metrics[f"slope_goal_{g}"] for g in range(n_goals)], axis=1)
            goal = np.clip(np.nan_to_num(metrics["goal"]).astype(int), 0, n_goals - 1)
            metrics["goal_slope_scaled"] = per_goal[np.arange(len(goal)), goal]
        return metrics

    def compress_metrics(self) -> Path:
        """Replace metrics.csv by metrics.csv.gz (gzip level 9, no timestamp: the same rows give the
        same bytes), and competence.csv by competence.csv.gz where the run has one; a no-op when only the .gz
        exists. For finished runs: a run goes on appending to
        metrics.csv, so resuming needs it uncompressed."""
        source, target = self.folder / METRICS_FILE, self.folder / METRICS_GZ_FILE
        if not source.is_file():
            if target.is_file():
                return target
            raise PemjError(f"{source} does not exist; nothing to compress")
        atomic_write_bytes(target, gzip.compress(source.read_bytes(), compresslevel=9, mtime=0))
        source.unlink()
        from pemj.experiment.competence import compress_competence

        compress_competence(self.folder)
        return target

    # --- checkpoints and arrays ----------------------------------------------------------------

    def save_checkpoint(self, state: Mapping[str, Any]) -> None:
        """Write ``state`` (nested dicts, lists, tuples, numpy arrays and scalars, torch tensors, Python
        scalars, strings, None) atomically as :data:`CHECKPOINT_FILE`; :meth:`load_checkpoint` returns it
        with the same types and bits."""
        arrays: dict[str, np.ndarray] = {}
        identity = self.identity(int(state["iteration"])) if "iteration" in state else None
        tree = _encode({"format": CHECKPOINT_FORMAT, "run_identity": identity, **state}, arrays)
        buffer = io.BytesIO()
        np.savez(buffer, **arrays, **{_TREE_KEY: np.array(json.dumps(tree))})
        atomic_write_bytes(self.folder / CHECKPOINT_FILE, buffer.getvalue())

    def load_checkpoint(self) -> dict[str, Any] | None:
        """The last checkpoint, or None; loads arrays and JSON only (``allow_pickle=False``)."""
        path = self.folder / CHECKPOINT_FILE
        if not path.is_file():
            if (self.folder / LEGACY_CHECKPOINT_FILE).is_file():
                raise PemjError(f"{self.folder / LEGACY_CHECKPOINT_FILE} is a pickle from an older pemj, which this "
                                "pemj does not load (unpickling can run code); delete it to restart the run from "
                                "iteration 0")
            return None
        try:
            with np.load(path, allow_pickle=False) as archive:
                arrays = {name: archive[name] for name in archive.files}
            tree = json.loads(str(arrays.pop(_TREE_KEY)))
            payload = _decode(tree, arrays)
        except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile, zlib.error):
            raise PemjError(f"{path} is damaged or not a pemj checkpoint; delete it to restart the run "
                            "from iteration 0") from None
        if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
            found = payload.get("format") if isinstance(payload, dict) else None
            raise PemjError(f"{path} has checkpoint format {found}, this pemj reads {CHECKPOINT_FORMAT}; "
                            "delete it to restart the run from iteration 0")
        identity = payload.pop("run_identity", None)
        if identity is not None:  # checkpoints written before the identity existed carry none
            mismatch = self._identity_mismatch(identity, payload.get("iteration"))
            if mismatch and mismatch.startswith(METRICS_FILE):  # the rows are what changed, most likely
                raise PemjError(f"{self.folder / METRICS_FILE} does not match {path} ({mismatch}); restore "
                                f"{METRICS_FILE} if you can, or delete {CHECKPOINT_FILE} to restart the run from "
                                "iteration 0")
            if mismatch:
                raise PemjError(f"{path} does not belong to this run ({mismatch}); delete it to restart the run "
                                "from iteration 0")
        return payload

    def checkpoint_iteration(self) -> int:
        """The iteration a resume starts from: the checkpoint's (read from its JSON member alone), 0 without one.
        run.json's ``iterations_done`` can lag one checkpoint behind it after a kill between the two writes."""
        path = self.folder / CHECKPOINT_FILE
        if not path.is_file():
            return 0
        try:
            with np.load(path, allow_pickle=False) as archive:
                tree = json.loads(str(archive[_TREE_KEY]))
            return int(tree["iteration"])
        except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile, zlib.error):
            raise PemjError(f"{path} is damaged or not a pemj checkpoint; delete it to restart the run "
                            "from iteration 0") from None

    def remove_stale_temporaries(self) -> list[Path]:
        """Remove the partial ``.<name>.*.tmp`` files a killed writer left in the folder (call with its lock held);
        returns them."""
        stale = sorted(self.folder.glob(".*.tmp"))
        for path in stale:
            path.unlink(missing_ok=True)
        return stale

    def _metrics_digest(self, rows: int) -> str | None:
        """sha256 of metrics.csv's header and first ``rows`` rows as written, or None if it holds fewer."""
        digest, index = hashlib.sha256(), -1
        try:
            with open(self.folder / METRICS_FILE, "rb") as handle:
                for index, line in enumerate(handle):
                    if index > rows:
                        break
                    if not line.endswith(b"\n"):
                        return None
                    digest.update(line)
                else:
                    if index < rows:
                        return None
        except FileNotFoundError:
            return None
        return digest.hexdigest()

    def identity(self, iteration: int) -> dict[str, Any]:
        """What ties a checkpoint at ``iteration`` to this run folder: the hash of its config.yaml (the resolved
        config, the seed included), the iteration, and the hash of the metrics rows written before it."""
        path = self.folder / CONFIG_FILE
        config = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None
        return {"config_sha256": config, "iteration": int(iteration),
                "rows_sha256": self._metrics_digest(int(iteration))}

    def _identity_mismatch(self, identity: Mapping[str, Any], iteration: Any) -> str | None:
        """Why a checkpoint's ``identity`` does not fit this folder (its config, its iteration, its rows), or None."""
        if identity.get("iteration") != iteration:
            return f"it says iteration {iteration} but was written at iteration {identity.get('iteration')}"
        if identity.get("config_sha256") is not None:
            try:
                config = (self.folder / CONFIG_FILE).read_bytes()
            except OSError:
                return "the folder has no config.yaml"
            if hashlib.sha256(config).hexdigest() != identity["config_sha256"]:
                return "it was written by a run with another config or seed"
        digest = self._metrics_digest(int(iteration))
        if digest == identity.get("rows_sha256"):
            return None
        if digest is None:
            return (f"{METRICS_FILE} holds {self._whole_rows(int(iteration))} whole rows and the checkpoint was "
                    f"written after {iteration}: {METRICS_FILE} was cut or damaged")
        return (f"{METRICS_FILE}'s first {iteration} rows are not the ones the checkpoint was written after: "
                f"{METRICS_FILE} was edited or damaged, or the checkpoint is another run's")

    def _whole_rows(self, most: int) -> int:
        """How many whole rows (ending in a newline) metrics.csv holds after its header, counting up to ``most``."""
        rows = 0
        with contextlib.suppress(FileNotFoundError), open(self.folder / METRICS_FILE, "rb") as handle:
            for index, line in enumerate(handle):
                if not line.endswith(b"\n") or index > most:
                    break
                rows = index
        return rows

    def save_arrays(self, name: str, arrays: Mapping[str, np.ndarray]) -> None:
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays)
        atomic_write_bytes(self.folder / name, buffer.getvalue())

    def load_arrays(self, name: str) -> dict[str, np.ndarray] | None:
        path = self.folder / name
        if not path.is_file():
            return None
        with np.load(path) as data:
            return {key: data[key] for key in data.files}

