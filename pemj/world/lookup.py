"""The authors' simulator: a look-up world behind the gantry's interface (AC §2.3).

There is no physics, no time and no rendering: a move is a line of whole-millimetre points, and each
point's frame is looked up in the run's dataset (pemj's scan, a ``.npz``, or a folder of
``x{XXX}_y{YYY}.jpeg`` frames). A move to the normalised command p (2,) goes as in the authors' code:

1. the target is clip(p, 0, 1) · ``motor_range_mm``, the authors' 750 · p clamped to [0, 750] mm
   (AC §2.2, §6.7);
2. the start is the previous *command* (float mm, (0, 0) after :meth:`LookupWorld.reset`); both start
   and target are truncated to whole mm (``int()``: towards zero, so down for the non-negative commands);
3. :func:`bresenham_line` joins them: max(|Δx|, |Δy|) + 1 points, both endpoints included;
4. :func:`round_to_grid` takes each point to the nearest multiple of the grid step,
   floor((v + step / 2) / step) · step, so ties go up (on the 5 mm grid an integer point never ties;
   on a 50 mm grid 25 mm goes to 50 mm);
5. every point is one sample: its position is the rounded point / ``motor_range_mm``, its frame the
   dataset's frame at that grid point. A move's first sample repeats the previous move's last one, a
   zero-length move has one sample, and a 750 mm move 751;
6. the target, clamped but not truncated, becomes the next move's start.

The dataset's frames are indexed by their grid points (``Dataset.grid_mm``, the positions in the
authors' file names), which must lie on the ``dataset.grid_step_mm`` grid and cover every grid point
a command can reach, 0..``motor_range_mm`` on both axes.

Determinism: nothing is random, so the same commands from the same :meth:`~LookupWorld.reset` give the
same samples; :meth:`~LookupWorld.state` is the previous command, all a checkpoint needs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from pemj.common.config import SimConfig
from pemj.common.errors import PemjError

GRID_TOLERANCE_MM = 1e-6
"""How far a dataset's grid point may lie from a multiple of the grid step and still count as on it, mm."""
NO_FRAME = -1
"""Entry of :attr:`LookupWorld.table` where the dataset has no frame."""


def truncate_mm(position_mm: Sequence[float] | np.ndarray) -> np.ndarray:
    """Positions (..., 2) mm → whole mm, (..., 2) int64, truncated towards zero as the authors' ``int()``."""
    return np.trunc(np.asarray(position_mm, dtype=np.float64)).astype(np.int64)


def bresenham_line(start: Sequence[int], end: Sequence[int]) -> np.ndarray:
    """The Bresenham line from ``start`` to ``end`` (2,) whole mm: (n, 2) int64, n = max(|Δx|, |Δy|) + 1.

    The authors' variant (AC §2.3): the line is walked one step at a time along its major axis (x unless
    |Δy| > |Δx|), from the endpoint with the smaller major coordinate; an error term starts at
    ⌊Δmajor / 2⌋ and loses |Δminor| per point, and when it drops below 0 the minor coordinate takes a
    step towards the other endpoint and the term gains Δmajor. Walked from the far end, the points are
    then put in order from ``start`` to ``end``, so a line and its reverse hold the same points.
    After k points the minor axis has stepped max(0, ⌈(k · |Δminor| − ⌊Δmajor / 2⌋) / Δmajor⌉) times:
    that closed form is what is computed here, for all points at once.
    """
    (x0, y0), (x1, y1) = (tuple(int(value) for value in point) for point in (start, end))
    steep = abs(y1 - y0) > abs(x1 - x0)
    if steep:
        x0, y0, x1, y1 = y0, x0, y1, x1
    reverse = x0 > x1
    if reverse:
        x0, y0, x1, y1 = x1, y1, x0, y0
    major, minor = x1 - x0, abs(y1 - y0)
    step = 1 if y0 < y1 else -1
    k = np.arange(major + 1, dtype=np.int64)
    steps = np.maximum(0, -((major // 2 - k * minor) // max(major, 1)))
    along, across = x0 + k, y0 + step * steps
    points = np.stack([across, along] if steep else [along, across], axis=1)
    return points[::-1].copy() if reverse else points


def round_to_grid(values_mm: Any, step_mm: float) -> np.ndarray:
    """Values (...) mm → the nearest multiple of ``step_mm``, float64, ties up: floor((v + step/2) / step) · step
    (the authors' ``round2mul``, AC §2.3)."""
    return np.floor((np.asarray(values_mm, dtype=np.float64) + step_mm / 2.0) / step_mm) * step_mm


@dataclass(frozen=True, eq=False)
class LookupMove:
    """The samples of one look-up move, in path order (n ≥ 1: a zero-length move has one).

    ``points_mm`` (n, 2) int64: the Bresenham points, whole mm.
    ``positions_mm`` (n, 2) float64: each point rounded to the grid, mm: the sample positions.
    ``positions`` (n, 2) float64: the same / ``motor_range_mm`` (normalised, in [0, 1]).
    ``dataset_indices`` (n,) int64: each sample's frame, an index into the dataset.
    ``target_mm`` (2,) float64: the clamped command, mm (the next move's start).
    ``settled``: always True; nothing moves, so every move reaches its (truncated) target.
    """

    points_mm: np.ndarray
    positions_mm: np.ndarray
    positions: np.ndarray
    dataset_indices: np.ndarray
    target_mm: np.ndarray
    settled: bool = True

    @property
    def look_mm(self) -> np.ndarray:
        """Where the camera looks at each sample, (n, 2) mm: the sample positions (the authors' camera hangs
        straight down from the carriage)."""
        return self.positions_mm

    @property
    def heading_deg(self) -> np.ndarray:
        """The camera's heading at each sample, (n,) degrees: always 0 (the carriage does not turn)."""
        return np.zeros(len(self.points_mm))

    def __len__(self) -> int:
        return len(self.points_mm)


class LookupWorld:
    """The authors' look-up simulator over ``dataset`` (module doc), with :class:`pemj.world.sim.Gantry`'s interface.

    ``sim_config``: its ``motor_range_mm`` (the other keys are the gantry's); ``dataset``: a
    :class:`pemj.world.dataset.Dataset`, whose frames and grid points it reads and never changes;
    ``grid_step_mm``: the dataset's grid step (``dataset.grid_step_mm``). Raises a one-line
    :class:`PemjError` when the dataset's points are off that grid, doubled, or do not cover the motor range.
    The look-up world is the authors' 2-axis rig and stays 2-D: a dataset of another body (N ≠ 2 actuators,
    docs/bodies.md) is refused in one line.
    """

    motor_names = ("x", "y")
    """The authors' two axes, the gantry's actuator names."""
    motor_size = 2

    def __init__(self, sim_config: SimConfig, dataset: Any, grid_step_mm: float) -> None:
        held = np.asarray(dataset.grid_mm).shape
        if len(held) != 2 or held[1] != self.motor_size:
            raise PemjError(f"the look-up world is the authors' 2-axis rig; a body with {held[-1]} actuators cannot "
                            "move in it: set sim.world=gantry (the MuJoCo world runs every body)")
        self.config = sim_config
        self.grid_step_mm = float(grid_step_mm)
        self.frames = dataset.frames
        self.table = self._grid_table(np.asarray(dataset.grid_mm, dtype=np.float64))
        """(nx, ny) int64: the dataset index of the frame at grid point (ix · step, iy · step), or :data:`NO_FRAME`."""
        self._check_coverage()
        self._previous_mm = np.zeros(2)
        self.reset()

    def _grid_table(self, grid_mm: np.ndarray) -> np.ndarray:
        step = self.grid_step_mm
        if grid_mm.ndim != 2 or grid_mm.shape[1] != 2 or len(grid_mm) == 0:
            raise PemjError(f"the look-up world needs a dataset of (N, 2) grid points, not {grid_mm.shape}")
        cells = np.rint(grid_mm / step).astype(np.int64)
        off_grid = np.any(np.abs(cells * step - grid_mm) > GRID_TOLERANCE_MM, axis=1) | np.any(cells < 0, axis=1)
        off = np.flatnonzero(off_grid)
        if off.size:
            x, y = grid_mm[off[0]]
            raise PemjError(f"the dataset's frame at ({x:g}, {y:g}) mm is not on the {step:g} mm grid; set "
                            "dataset.grid_step_mm to the dataset's grid step")
        table = np.full(tuple(cells.max(axis=0) + 1), NO_FRAME, dtype=np.int64)
        table[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
        if np.count_nonzero(table != NO_FRAME) != len(cells):
            flat = cells[:, 0] * table.shape[1] + cells[:, 1]
            values, counts = np.unique(flat, return_counts=True)
            ix, iy = divmod(int(values[np.argmax(counts > 1)]), table.shape[1])
            raise PemjError(f"the dataset holds two frames at ({ix * step:g}, {iy * step:g}) mm; keep one")
        return table

    def _check_coverage(self) -> None:
        """Every grid point a command can reach (0..motor range, both axes) must have a frame."""
        step = self.grid_step_mm
        last = int(round_to_grid(np.trunc(self.config.motor_range_mm), step) / step + 0.5)
        reach = np.full((last + 1, last + 1), NO_FRAME, dtype=np.int64)
        held = self.table[:last + 1, :last + 1]
        reach[:held.shape[0], :held.shape[1]] = held
        missing = np.argwhere(reach == NO_FRAME)
        if missing.size:
            x, y = missing[0] * step
            held = np.argwhere(self.table != NO_FRAME) * step
            spacing = [np.diff(np.unique(held[:, axis])) for axis in range(2)]
            coarser = min((float(d.min()) for d in spacing if d.size), default=step)
            hint = (f"its frames lie on a {coarser:g} mm grid: set dataset.grid_step_mm={coarser:g}"
                    if coarser > step + GRID_TOLERANCE_MM else
                    "use a dataset that covers sim.motor_range_mm or lower it")
            raise PemjError(f"the dataset has no frame at ({x:g}, {y:g}) mm, which the look-up world reaches "
                            f"(0..{self.config.motor_range_mm:g} mm on a {step:g} mm grid, {len(missing)} points "
                            f"missing); {hint}")

    @property
    def position_mm(self) -> np.ndarray:
        """The previous command, where the next move starts: (2,) float64 mm."""
        return self._previous_mm.copy()

    @property
    def position(self) -> np.ndarray:
        """:attr:`position_mm`, by the name :class:`pemj.world.sim.Body` gives it."""
        return self.position_mm

    def reset(self, position_mm: Sequence[float] | None = None) -> None:
        """Start the next move at ``position_mm`` (2,) mm, clamped to [0, ``motor_range_mm``] (default: the
        authors' (0, 0))."""
        start = np.asarray((0.0, 0.0) if position_mm is None else position_mm, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(start)):
            raise PemjError(f"look-up world position must be finite, not {start.tolist()}")
        self._previous_mm = np.clip(start, 0.0, self.config.motor_range_mm)

    def normalised_to_mm(self, p: Sequence[float]) -> np.ndarray:
        """Normalised command (2,) → mm (2,): clamped to [0, 1]², then × ``motor_range_mm`` (AC §2.2), as the
        gantry's."""
        return np.clip(np.asarray(p, dtype=np.float64), 0.0, 1.0) * self.config.motor_range_mm

    def mm_to_normalised(self, p_mm: Sequence[float] | np.ndarray) -> np.ndarray:
        """Positions (..., 2) mm → normalised, / ``motor_range_mm`` (not clamped), as the gantry's."""
        return np.asarray(p_mm, dtype=np.float64) / self.config.motor_range_mm

    def look_at(self, commands: np.ndarray) -> np.ndarray:
        """Where the camera would look at each normalised command (k, 2), (k, 2) float64 mm: the clamped
        command × ``motor_range_mm`` (the carriage position), as :meth:`pemj.world.sim.Body.look_at`."""
        commands = np.asarray(commands, dtype=np.float64).reshape(-1, 2)
        return np.clip(commands, 0.0, 1.0) * self.config.motor_range_mm

    def views_at(self, commands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where the camera would look, (k, 2) mm, and its heading, (k,) degrees (always 0), after a move to each
        normalised command (k, 2), as :meth:`pemj.world.sim.Body.views_at`."""
        looks = self.look_at(commands)
        return looks, np.zeros(len(looks))

    def render_commands(self, commands: np.ndarray) -> np.ndarray:
        """The frame a move to each normalised command (k, 2) ends on, (k, 64, 64) uint8: the frame of its grid
        point (the command in mm, truncated to whole mm, rounded to the grid, as :meth:`move`'s last sample)."""
        targets = np.asarray(commands, dtype=np.float64).reshape(-1, 2)
        if not np.all(np.isfinite(targets)):
            raise PemjError("look-up world commands must be finite")
        points = truncate_mm(self.normalised_to_mm(targets))
        cells = np.rint(round_to_grid(points, self.grid_step_mm) / self.grid_step_mm).astype(np.int64)
        return self.frames[self.table[cells[:, 0], cells[:, 1]]]

    def normalise(self, p_mm: Sequence[float] | np.ndarray) -> np.ndarray:
        """:meth:`mm_to_normalised`, by the name :class:`pemj.world.sim.Body` gives it."""
        return self.mm_to_normalised(p_mm)

    def move(self, target: Sequence[float]) -> LookupMove:
        """Move to the normalised target (2,) (clamped to [0, 1]²) and return its samples (module doc)."""
        target = np.asarray(target, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(target)):
            raise PemjError(f"look-up world target must be finite, not {target.tolist()}")
        target_mm = self.normalised_to_mm(target)
        points = bresenham_line(truncate_mm(self._previous_mm), truncate_mm(target_mm))
        positions_mm = round_to_grid(points, self.grid_step_mm)
        cells = np.rint(positions_mm / self.grid_step_mm).astype(np.int64)
        indices = self.table[cells[:, 0], cells[:, 1]]
        self._previous_mm = target_mm
        return LookupMove(points_mm=points, positions_mm=positions_mm, positions=self.mm_to_normalised(positions_mm),
                          dataset_indices=indices, target_mm=target_mm)

    def render(self) -> np.ndarray:
        """The frame at the current position, (64, 64) uint8: the frame of its grid point, as a move's last
        sample there would be (truncated to whole mm, rounded to the grid)."""
        cell = np.rint(round_to_grid(truncate_mm(self._previous_mm), self.grid_step_mm) / self.grid_step_mm)
        return self.frames[self.table[int(cell[0]), int(cell[1])]].copy()

    def render_states(self, move: LookupMove, indices: Sequence[int] | np.ndarray) -> np.ndarray:
        """The frames of the chosen samples of ``move``, (k, 64, 64) uint8: the dataset's frames, copied."""
        chosen = np.asarray(indices, dtype=np.int64).reshape(-1)
        return self.frames[move.dataset_indices[chosen]]

    def state(self) -> np.ndarray:
        """A checkpoint: the previous command, (2,) float64 mm."""
        return self._previous_mm.copy()

    def restore(self, state: np.ndarray) -> None:
        """Return to a :meth:`state` checkpoint; the continuation is identical."""
        state = np.asarray(state, dtype=np.float64)
        if state.shape != (2,) or not np.all(np.isfinite(state)):
            raise PemjError(f"look-up world checkpoint has shape {state.shape}, it needs (2,) finite values; "
                            "was it saved in the gantry world (sim.world)?")
        self._previous_mm = state.copy()

    def close(self) -> None:
        """Nothing to free (no GL context); for the gantry's interface."""

    def __enter__(self) -> "LookupWorld":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
