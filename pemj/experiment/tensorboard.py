"""Live monitoring: a run's scalars as TensorBoard events, written while it runs (``run.tensorboard``).

:class:`ScalarWriter` listens to the loop's two events (:mod:`pemj.experiment.loop`: ``progress(iteration, row)``
after each iteration, ``on_checkpoint(iteration)`` after each checkpoint). It reads the metrics rows
and nothing else (and, at a checkpoint, the camera frames the run folder already holds), so a run's metrics
are the same, byte for byte, with and without it. The events go into the run folder itself:
``tensorboard --logdir RUN_DIR`` shows one run, and ``tensorboard --logdir GRID_DIR`` every run of a grid
side by side, each named by its experiment and seed (``exp1/seed0``). Besides the scalars: the resolved
config as text and its settings as hyperparameters (the HParams tab compares a grid's runs by the final
MSEs), at every checkpoint the camera's latest frame and a map of where the moves ended.

The step of every scalar is the metrics row's ``iteration`` (0-based, as in metrics.csv). A resumed run
starts again at its last checkpoint and recomputes the rows after it, as metrics.csv does; when it
writes its first row (at step ``s``) the writer

1. drops the events at steps ``s`` and later from the earlier event files (each rewritten atomically),
   so that the files hold every step once, whatever reads them;
2. opens its own event file with ``purge_step=s`` (TensorBoard's ``SessionLog.START``), so that a
   TensorBoard already showing the run forgets the steps it had read beyond the checkpoint;
3. names that file after the earlier ones (TensorBoard reads a run's files in name order, and the name
   starts with the creation second: it waits for the next second if an earlier file has this one).

Needs the ``tensorboard`` package (``pip install 'pemj[tensorboard]'``); torch's ``SummaryWriter``
writes the events.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from pemj.common.config import SimConfig
from pemj.common.errors import PemjError
from pemj.common.files import atomic_writer
from pemj.experiment.runlog import CONFIG_FILE, RunLog, desk_points

FOLDER = "."
"""Where in the run folder the event files go: the run folder itself, so that ``tensorboard --logdir GRID_DIR``
names each run by its experiment and seed (``exp1/seed0``)."""
INSTALL = "pip install 'pemj[tensorboard]'"
"""The install line of the optional extra."""
FLUSH_SECONDS = 5.0
"""Seconds between flushes of the event file while the run goes on (TensorBoard reloads every 5 s by
default); it is also flushed at every checkpoint and at the end."""
SCALARS: dict[str, str] = {
    "mse/forward": "forward_mse",
    "mse/inverse": "inverse_mse",
    "monitor/sigma": "sigma",
    "monitor/B": "buffer_size",
    "monitor/mse_slope": "mse_slope",
    "monitor/mse_slope_scaled": "mse_slope_scaled",
    "valence/system": "valence_system",
    "valence/goal": "valence_goal",
    "goal/current": "goal",
    "goal/error": "goal_error",
    "memory/size": "memory_size",
    "exploration/amplitude_mm": "amplitude_mm",
}
"""TensorBoard tag → the metrics column it plots (docs of the columns: :mod:`pemj.experiment.runlog`). ``monitor/B`` is
the goal-error buffer size B; ``monitor/mse_slope_scaled`` the MSE slope in ``monitor.threshold_units`` (what σ
and the system valence read); ``goal/error`` is missing on the iterations of a random command. Each goal's
error slope is ``goal_slope/g<g>`` besides (:func:`scalar_tags`)."""
HPARAM_METRICS = ("mse/forward", "mse/inverse")
"""The scalars the HParams tab compares the runs of a grid by."""
VISIT_CELLS = 32
"""Cells per axis of the ``exploration/visits`` image: where the carriage ended its moves so far."""
EVENT_FILE_MARK = "tfevents"
"""TensorBoard reads every file whose name holds this as an event file."""
_REWRITE_PREFIX = ".tensorboard-rewrite."
"""Name start of a rewrite's temporary file: without :data:`EVENT_FILE_MARK`, so TensorBoard never reads one."""


def scalar_tags(row: dict[str, Any]) -> dict[str, str]:
    """TensorBoard tag → metrics column for a row: :data:`SCALARS` and one ``goal_slope/g<g>`` per goal."""
    goals = sorted(int(name[len("slope_goal_"):]) for name in row if name.startswith("slope_goal_"))
    return {**SCALARS, **{f"goal_slope/g{g}": f"slope_goal_{g}" for g in goals}}


def hyperparameters(resolved: dict[str, Any], experiment: str) -> dict[str, Any]:
    """Every setting of a resolved config as one flat ``section.key`` mapping of bools, numbers and strings (lists
    as text), with the experiment's name: what the HParams tab lays a grid's runs out by."""
    flat: dict[str, Any] = {"experiment": experiment}
    for section, values in resolved.items():
        for key, value in (values or {}).items():
            flat[f"{section}.{key}"] = value if isinstance(value, (bool, int, float, str)) else str(value)
    return flat


def require_tensorboard() -> None:
    """A one-line :class:`PemjError` that names the install line when the tensorboard package is missing."""
    try:
        from torch.utils.tensorboard import SummaryWriter  # noqa: F401
    except ImportError:
        raise PemjError(f"run.tensorboard (--tensorboard) needs the tensorboard package; install it with {INSTALL}, "
                        "or leave TensorBoard off") from None


def event_files(folder: str | Path) -> list[Path]:
    """The event files in ``folder``, in the order TensorBoard reads them (by name)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return sorted(path for path in folder.iterdir() if path.is_file() and EVENT_FILE_MARK in path.name
                  and not path.name.startswith("."))


def drop_steps_from(path: Path, step: int) -> None:
    """Remove the events at ``step`` and later from the event file ``path`` (atomically), and the file
    when none of its scalars is left. A record cut short by a kill is dropped too."""
    from tensorboard.backend.event_processing.event_file_loader import RawEventFileLoader
    from tensorboard.compat.proto import event_pb2
    from tensorboard.summary.writer.record_writer import RecordWriter

    records = list(RawEventFileLoader(str(path)).Load())
    kept = [record for record in records if event_pb2.Event.FromString(record).step < step]
    if not any(event_pb2.Event.FromString(record).HasField("summary") for record in kept):
        path.unlink()
        return
    if len(kept) == len(records) and path.stat().st_size == _records_size(records):
        return
    with atomic_writer(path, prefix=_REWRITE_PREFIX) as stream:
        writer = RecordWriter(stream)
        for record in kept:
            writer.write(record)


def _records_size(records: list[bytes]) -> int:
    """Bytes of ``records`` as TFRecords (8-byte length, 4-byte length CRC, data, 4-byte data CRC)."""
    return sum(len(record) + 16 for record in records)


def _creation_second(path: Path) -> int:
    """The creation second in an event file's name (``events.out.tfevents.<seconds>.<host>...``); 0 if none."""
    parts = path.name.split(".")
    index = parts.index(EVENT_FILE_MARK) + 1 if EVENT_FILE_MARK in parts else len(parts)
    return int(parts[index]) if index < len(parts) and parts[index].isdigit() else 0


class ScalarWriter:
    """Writes each metrics row's :func:`scalar_tags` as TensorBoard scalars into ``run_folder`` (module docstring).

    Use its :meth:`progress` and :meth:`on_checkpoint` as the loop's listeners and :meth:`close` it at
    the end (:func:`pemj.experiment.loop.run_experiment` does this when ``run.tensorboard`` is on). Nothing is
    written before the first row, so a run that fails to start leaves no event file.
    """

    def __init__(self, run_folder: str | Path, flush_seconds: float = FLUSH_SECONDS) -> None:
        require_tensorboard()
        import numpy as np

        self.run_folder = Path(run_folder)
        self.folder = self.run_folder / FOLDER
        self.flush_seconds = flush_seconds
        self._writer: Any = None
        self._visits = np.zeros((VISIT_CELLS, VISIT_CELLS), dtype=np.int64)
        self._step = 0
        config = RunLog(self.run_folder).read_config() if (self.run_folder / CONFIG_FILE).is_file() else {}
        self._motor_range_mm = float((config.get("sim") or {}).get("motor_range_mm", SimConfig.motor_range_mm))
        """The units of the visits map: where the camera looked / ``sim.motor_range_mm`` (:func:`desk_points`)."""

    def progress(self, iteration: int, row: dict[str, Any]) -> None:
        """The loop's ``progress`` event: write ``row``'s scalars at step ``row["iteration"]``."""
        step = int(row["iteration"])
        if self._writer is None:
            self._open(step)
        for tag, column in scalar_tags(row).items():
            value = row.get(column)
            if value is not None:
                self._writer.add_scalar(tag, float(value), step)
        self._visit(*desk_points(row, self._motor_range_mm))
        self._step = step

    def on_checkpoint(self, iteration: int) -> None:
        """The loop's ``on_checkpoint`` event: the camera's latest frame and the map of visits as images, then
        flush, so the events on disk reach the checkpoint."""
        if self._writer is None:
            return
        import numpy as np

        video = self.run_folder / "video.npz"
        if video.is_file():
            with np.load(video, allow_pickle=False) as arrays:
                if len(arrays["frames"]):
                    self._writer.add_image("camera/latest", arrays["frames"][-1], self._step, dataformats="HW")
        if self._visits.any():
            shade = np.log1p(self._visits.astype(np.float64))
            image = (255 * shade / shade.max()).astype(np.uint8)[::-1]  # y up, as the exploration figure
            self._writer.add_image("exploration/visits", image, self._step, dataformats="HW")
        self._writer.flush()

    def _visit(self, x: Any, y: Any) -> None:
        """Count where the camera looked after a move in the visits map (:func:`desk_points`, in [0, 1]², clipped)."""
        if x is None or y is None:
            return
        cells = [min(max(int(float(value) * VISIT_CELLS), 0), VISIT_CELLS - 1) for value in (y, x)]
        self._visits[cells[0], cells[1]] += 1

    def close(self) -> None:
        """Flush and close the event file (a no-op if nothing was written)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def _open(self, first_step: int) -> None:
        """Truncate the earlier files at ``first_step`` and open this session's file after them (module docstring)."""
        from torch.utils.tensorboard import SummaryWriter

        self.folder.mkdir(parents=True, exist_ok=True)
        for path in event_files(self.folder):
            drop_steps_from(path, first_step)
        latest = max((_creation_second(path) for path in event_files(self.folder)), default=0)
        while int(time.time()) <= latest:
            time.sleep(latest + 1 - time.time())
        self._writer = SummaryWriter(str(self.folder), purge_step=first_step, flush_secs=self.flush_seconds)
        if first_step == 0:
            self._describe_run()
        else:
            self._count_earlier_visits(first_step)

    def _describe_run(self) -> None:
        """At a run's first step: its resolved config as text, and its settings as hyperparameters."""
        import yaml
        from torch.utils.tensorboard.summary import hparams

        config_file = self.run_folder / "config.yaml"
        if not config_file.is_file():
            return
        text = config_file.read_text()
        self._writer.add_text("config", "```yaml\n" + text + "\n```", 0)
        experiment = self.run_folder.parent.name if self.run_folder.name.startswith("seed") else self.run_folder.name
        for summary in hparams(hyperparameters(yaml.safe_load(text) or {}, experiment),
                               {tag: 0.0 for tag in HPARAM_METRICS}):
            self._writer.file_writer.add_summary(summary)

    def _count_earlier_visits(self, first_step: int) -> None:
        """A resumed run's visits map starts with the moves before its checkpoint (read from metrics.csv)."""
        import csv

        metrics = self.run_folder / "metrics.csv"
        if not metrics.is_file():
            return
        with open(metrics, newline="") as handle:
            for row in csv.DictReader(handle):
                if row.get("iteration", "").isdigit() and int(row["iteration"]) < first_step:
                    numbers = {key: float(row[key]) for key in ("look_x_mm", "look_y_mm", "position_x", "position_y")
                               if row.get(key)}
                    self._visit(*desk_points(numbers, self._motor_range_mm))
