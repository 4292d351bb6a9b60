"""Competence by execution: how close the inverse model takes the body to each outcome test goal
(docs/competence.md; the field's measure beside the paper's MSE).

At each evaluation, for every test goal g of :mod:`pemj.world.outcome_goals`:

1. the command c = clip(I(g), 0, 1), with no noise and no dropout;
2. the body placed at the settled pose of c (:meth:`pemj.world.sim.Body.settled_qpos`: the position actuators' targets,
   where a move to c comes to rest), on a second ``MjData``;
3. its frame rendered and encoded: the reached code r.

The row records ‖g − r‖ (code units, the paper's goal-error unit), the look-point error in mm (mean, median,
90th percentile), the heading error, and the share of goals reached within 25 and 50 mm, with the budget spent so
far: iterations, samples observed, memory writes, path length and simulated seconds of motion. Evaluations come
on two schedules, every ``evaluation.every`` iterations and every ``evaluation.every_samples`` samples observed,
so that every method has exact points on both axes.

An evaluation draws no random number and leaves no state behind (the world's second ``MjData``, the models in
inference mode), so metrics.csv is byte for byte the same with and without it.
"""

from __future__ import annotations

import csv
import gzip
import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pemj.common.config import EvaluationConfig
from pemj.common.errors import PemjError
from pemj.common.files import atomic_write_bytes, atomic_write_text

COMPETENCE_FILE = "competence.csv"
COMPETENCE_GZ_FILE = "competence.csv.gz"
PER_GOAL_FILE = "competence_goals.npz"
"""Each evaluation's per-goal look-point errors (mm) and code distances, for the desk maps."""
REACH_THRESHOLDS_MM = (25.0, 50.0)
"""A goal counts as reached within these look-point errors (mm): one and two desk cells."""
BUDGET_COLUMNS = ("samples_observed", "memory_writes", "path_mm", "motion_s")
"""The experience spent before an evaluation: path samples offered to the memory, memory writes, the look point's
path length (mm) and simulated seconds of motion (0 in the look-up world, where nothing moves)."""
MEASURE_COLUMNS = ("goals", "code_distance_mean", "code_distance_median", "look_error_mm_mean",
                   "look_error_mm_median", "look_error_mm_p90", "heading_error_deg_mean",
                   *(f"reached_{threshold:g}mm" for threshold in REACH_THRESHOLDS_MM))
COLUMNS = ("iteration", "schedule", "budget", *BUDGET_COLUMNS, *MEASURE_COLUMNS)
"""competence.csv's columns: ``iteration`` = iterations done before the evaluation; ``schedule`` and ``budget``:
which schedule asked for it and at which point (an iteration count, or a number of samples observed)."""


def heading_difference_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a − b| wrapped onto [0, 180] degrees, elementwise."""
    return np.abs((np.asarray(a, dtype=np.float64) - b + 180.0) % 360.0 - 180.0)


@dataclass(frozen=True)
class Reach:
    """One evaluation of every goal: ``look_error_mm`` (n,), ``code_distance`` (n,), ``heading_error_deg`` (n,)."""

    look_error_mm: np.ndarray
    code_distance: np.ndarray
    heading_error_deg: np.ndarray

    def summary(self) -> dict[str, float]:
        """The row's measure columns (:data:`MEASURE_COLUMNS`)."""
        look = self.look_error_mm
        return {"goals": len(look),
                "code_distance_mean": float(self.code_distance.mean()),
                "code_distance_median": float(np.median(self.code_distance)),
                "look_error_mm_mean": float(look.mean()), "look_error_mm_median": float(np.median(look)),
                "look_error_mm_p90": float(np.percentile(look, 90)),
                "heading_error_deg_mean": float(self.heading_error_deg.mean()),
                **{f"reached_{threshold:g}mm": float(np.mean(look <= threshold)) for threshold in REACH_THRESHOLDS_MM}}


def execute(commands: np.ndarray, world: Any, encode: Callable[[np.ndarray], np.ndarray], goals: Any,
            goal_codes: np.ndarray) -> Reach:
    """Execute ``commands`` (n, N) for the n goals in ``world`` (settled poses, rendered, encoded by ``encode``)
    and measure how far each lands from its goal (``goals``: :class:`pemj.world.outcome_goals.TestGoals`; ``goal_codes``
    (n, code_size) their codes)."""
    commands = np.clip(np.asarray(commands, dtype=np.float64), 0.0, 1.0)
    reached_codes = encode(world.render_commands(commands))
    look, heading = world.views_at(commands)
    return Reach(look_error_mm=np.linalg.norm(look - goals.look_mm, axis=1),
                 code_distance=np.linalg.norm(np.asarray(goal_codes, dtype=np.float64) - reached_codes, axis=1),
                 heading_error_deg=heading_difference_deg(heading, goals.heading_deg))


@dataclass
class Experience:
    """The experience a run has had so far (:data:`BUDGET_COLUMNS`)."""

    samples_observed: int = 0
    memory_writes: int = 0
    path_mm: float = 0.0
    motion_s: float = 0.0

    def add(self, samples: int, writes: int, path_mm: float, motion_s: float) -> None:
        self.samples_observed += int(samples)
        self.memory_writes += int(writes)
        self.path_mm += float(path_mm)
        self.motion_s += float(motion_s)

    def row(self) -> dict[str, Any]:
        return {"samples_observed": self.samples_observed, "memory_writes": self.memory_writes,
                "path_mm": self.path_mm, "motion_s": self.motion_s}


@dataclass
class CompetenceRecord:
    """A run's competence evaluations: the schedules, the rows, each row's per-goal errors, and the experience
    counters; :meth:`state` and :meth:`restore` carry it through checkpoints."""

    settings: EvaluationConfig
    final_iteration: int
    experience: Experience = field(default_factory=Experience)
    rows: list[dict[str, Any]] = field(default_factory=list)
    per_goal_look_mm: list[np.ndarray] = field(default_factory=list)
    per_goal_code: list[np.ndarray] = field(default_factory=list)
    next_samples: int = 0
    last_iteration_evaluated: int = -1
    measurements: int = 0
    """Evaluations made (a point of both schedules at once is one measurement and two rows)."""
    goal_look_mm: np.ndarray | None = None
    """(n, 2) where each test goal looks, mm, for the desk maps (written beside the per-goal errors)."""
    baseline_mm: dict[str, float] = field(default_factory=dict)
    """The trivial policies' mean errors over the goals (:class:`pemj.world.outcome_goals.TestGoals`)."""

    def evaluations_in_run(self, iterations: int, samples_per_iteration: float) -> float:
        """How many measurements a run of ``iterations`` makes at ``samples_per_iteration``: both schedules' points
        (for the benchmark's projection of the cost onto a whole run)."""
        return (iterations // self.settings.every + 1
                + samples_per_iteration * iterations // self.settings.every_samples + 1)

    def due(self, iteration: int) -> list[tuple[str, int]]:
        """The (schedule, budget) points that fall due now, after ``iteration`` iterations."""
        points = []
        if iteration != self.last_iteration_evaluated and (
                iteration % self.settings.every == 0 or iteration == self.final_iteration):
            points.append(("iterations", iteration))
        while self.experience.samples_observed >= self.next_samples:
            points.append(("samples", self.next_samples))
            self.next_samples += self.settings.every_samples
        return points

    def add(self, iteration: int, points: list[tuple[str, int]], reach: Reach) -> None:
        summary = reach.summary()
        self.measurements += 1
        for schedule, budget in points:
            self.rows.append({"iteration": iteration, "schedule": schedule, "budget": budget,
                              **self.experience.row(), **summary})
            self.per_goal_look_mm.append(reach.look_error_mm.astype(np.float32))
            self.per_goal_code.append(reach.code_distance.astype(np.float32))
            if schedule == "iterations":
                self.last_iteration_evaluated = iteration

    def state(self) -> dict[str, Any]:
        return {"experience": self.experience.row(), "rows": [dict(row) for row in self.rows],
                "per_goal_look_mm": np.stack(self.per_goal_look_mm) if self.per_goal_look_mm else None,
                "per_goal_code": np.stack(self.per_goal_code) if self.per_goal_code else None,
                "next_samples": self.next_samples, "last_iteration_evaluated": self.last_iteration_evaluated,
                "measurements": self.measurements}

    def restore(self, state: dict[str, Any]) -> None:
        self.experience = Experience(**state["experience"])
        self.rows = [dict(row) for row in state["rows"]]
        self.per_goal_look_mm = [] if state["per_goal_look_mm"] is None else list(state["per_goal_look_mm"])
        self.per_goal_code = [] if state["per_goal_code"] is None else list(state["per_goal_code"])
        self.next_samples = int(state["next_samples"])
        self.last_iteration_evaluated = int(state["last_iteration_evaluated"])
        self.measurements = int(state["measurements"])

    def write(self, folder: str | Path) -> None:
        """Write competence.csv and the per-goal arrays into the run folder (each atomic: a reader never sees half
        a file)."""
        folder = Path(folder)
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(COLUMNS)
        for row in self.rows:
            writer.writerow([_format(row[column]) for column in COLUMNS])
        atomic_write_text(folder / COMPETENCE_FILE, buffer.getvalue())
        if self.rows:
            arrays = io.BytesIO()
            np.savez_compressed(arrays, look_error_mm=np.stack(self.per_goal_look_mm),
                                code_distance=np.stack(self.per_goal_code),
                                iteration=np.array([row["iteration"] for row in self.rows]),
                                schedule=np.array([row["schedule"] for row in self.rows]),
                                budget=np.array([row["budget"] for row in self.rows]),
                                **({} if self.goal_look_mm is None else {"goal_look_mm": self.goal_look_mm}),
                                **{f"baseline_{name}_mm": np.float64(value)
                                   for name, value in self.baseline_mm.items()})
            atomic_write_bytes(folder / PER_GOAL_FILE, arrays.getvalue())


def _format(value: Any) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return str(int(value))
    return repr(float(value))


def competence_path(folder: str | Path) -> Path | None:
    """The run folder's competence.csv, or its .gz, or None when the run has neither."""
    folder = Path(folder)
    for name in (COMPETENCE_FILE, COMPETENCE_GZ_FILE):
        if (folder / name).is_file():
            return folder / name
    return None


def read_competence_rows(folder: str | Path) -> list[list[str]] | None:
    """competence.csv's rows as text cells, the header first (None: the run has no competence file); a damaged
    file is refused in one line."""
    path = competence_path(folder)
    if path is None:
        return None
    opener = gzip.open if path.suffix == ".gz" else open
    try:
        with opener(path, "rt", newline="") as handle:
            rows = list(csv.reader(handle))
    except (OSError, EOFError, UnicodeDecodeError) as error:
        raise PemjError(f"{path} cannot be read ({type(error).__name__}); it is damaged") from None
    if not rows or tuple(rows[0]) != COLUMNS:
        raise PemjError(f"{path} has other columns than pemj writes; it is damaged or from another version")
    return rows


def read_competence(folder: str | Path) -> dict[str, np.ndarray] | None:
    """competence.csv as columns (``schedule`` as str, the rest float64); None when the run has none."""
    rows = read_competence_rows(folder)
    if rows is None:
        return None
    body = rows[1:]
    table: dict[str, np.ndarray] = {}
    for k, column in enumerate(COLUMNS):
        cells = [row[k] for row in body]
        table[column] = np.array(cells) if column == "schedule" else np.array(cells, dtype=np.float64)
    return table


def compress_competence(folder: str | Path) -> None:
    """Replace competence.csv by competence.csv.gz (gzip level 9, no timestamp), as the metrics are; a no-op when
    the run has no competence.csv."""
    source = Path(folder) / COMPETENCE_FILE
    if source.is_file():
        atomic_write_bytes(Path(folder) / COMPETENCE_GZ_FILE, gzip.compress(source.read_bytes(), compresslevel=9,
                                                                             mtime=0))
        source.unlink()
