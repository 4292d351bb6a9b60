"""Replay a finished run's moves in its world from the commands its metrics recorded: no learning, no frames.

A run's metrics hold each move's command (``command_<actuator>``: ``command_x``/``command_y`` on the gantry), its
samples and its path, but not how long the body took: the simulated duration of a move is never logged. Both
worlds are deterministic given the commands (docs/worlds.md): the loop resets the world where command 0 puts it
(the gantry's (0, 0)) and then only moves it, one command an iteration. So a fresh world driven through the
recorded commands, in order, makes the run's moves again, and :func:`replay_moves` checks that it did, move by
move, against the metrics' ``samples``, ``path_mm`` and end position. A body is replayed with physics only
(``render=False``, no GL), the look-up world over a frameless stand-in for the dataset: a move there reads only
the dataset's grid.
The physics costs about what it did in the run (a few seconds for 5000 moves).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pemj.common.config import Config

PATH_TOLERANCE_MM = 1e-6
"""How far a replayed move's path length and end position may lie from the recorded ones and still match, mm
(the metrics hold floats at full precision, so a faithful replay matches to rounding)."""


@dataclass(frozen=True)
class ReplayedMoves:
    """The moves of one run, replayed (n moves, in iteration order).

    ``samples`` (n,) int64: samples of each move. ``path_mm`` (n,) float64: path length through the samples, mm.
    ``duration_s`` (n,) float64: the gantry's simulated time from the first to the last sample, s; NaN in the
    look-up world, which has no time (AC §2.3). ``matches`` (n,) bool: the replayed move has the recorded
    samples, path and end position. ``first_positions_mm`` (k, 2) float64 and ``first_times_s`` (k,) float64:
    where the camera looked at the first move's samples (the gantry's carriage positions) and their times (the
    look-up world: the sample index).
    """

    samples: np.ndarray
    path_mm: np.ndarray
    duration_s: np.ndarray
    matches: np.ndarray
    first_positions_mm: np.ndarray
    first_times_s: np.ndarray


@dataclass(frozen=True)
class _FramelessDataset:
    """The two fields :class:`pemj.world.lookup.LookupWorld` reads of a dataset: every grid point of the motor range,
    each with an empty (1, 1) frame that a replay never looks at."""

    grid_mm: np.ndarray
    frames: np.ndarray


def fresh_world(config: Config) -> Any:
    """A fresh world of ``config.sim.world`` that moves but never renders, reset where command 0 puts it, as the
    loop's."""
    if config.sim.world == "lookup":
        from pemj.world.lookup import LookupWorld

        step = config.dataset.grid_step_mm
        axis = np.arange(int(np.ceil(config.sim.motor_range_mm / step)) + 2) * step
        grid = np.stack(np.meshgrid(axis, axis, indexing="ij"), axis=-1).reshape(-1, 2)
        world = LookupWorld(config.sim, _FramelessDataset(grid, np.zeros((len(grid), 1, 1), np.uint8)), step)
    else:
        from pemj.world.sim import Body

        world = Body(config.sim, render=False)
    world.reset()
    return world


def replay_moves(config: Config, metrics: dict[str, np.ndarray]) -> ReplayedMoves:
    """Replay the moves of a run whose resolved config is ``config`` and whose metrics
    (:meth:`pemj.experiment.runlog.RunLog.read_metrics`) are ``metrics``: every row's command, in order (module doc)."""
    world = fresh_world(config)
    names = tuple(world.motor_names)
    commands = np.stack([metrics[f"command_{name}"] for name in names], axis=1)
    recorded_end = np.stack([metrics[f"position_{name}"] for name in names], axis=1)
    n = len(commands)
    samples, path, duration = np.zeros(n, np.int64), np.zeros(n), np.full(n, np.nan)
    end = np.zeros((n, len(names)))
    first_positions, first_times = np.zeros((0, 2)), np.zeros(0)
    try:
        for t, command in enumerate(commands):
            move = world.move(command)
            positions = np.asarray(move.look_mm, dtype=np.float64)
            samples[t] = len(positions)
            path[t] = float(np.sum(np.linalg.norm(np.diff(positions, axis=0), axis=1)))
            end[t] = move.positions[-1]
            times = getattr(move, "times_s", None)
            if times is not None:
                duration[t] = float(move.duration_s)
            if t == 0:
                first_positions = positions.copy()
                clock = np.arange(len(positions), dtype=np.float64) if times is None else np.asarray(times, np.float64)
                first_times = clock - clock[0]
    finally:
        world.close()
    matches = ((samples == metrics["samples"]) & (np.abs(path - metrics["path_mm"]) <= PATH_TOLERANCE_MM)
               & np.all(np.abs(end - recorded_end) * config.sim.motor_range_mm <= PATH_TOLERANCE_MM, axis=1))
    return ReplayedMoves(samples, path, duration, matches, first_positions, first_times)
