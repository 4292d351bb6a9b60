"""Multi-level monitoring of prediction-error dynamics (paper §2.5–2.7; OC §5). numpy only.

Two levels are tracked:

* **goal level** – one FIFO buffer of prediction errors per goal, of common maximum size
  ``B``; the least-squares slope of each buffer is that goal's learning progress. These
  slopes drive goal selection (:class:`GoalSelector`).
* **general level** – a FIFO of the forward model's test-set MSE, appended every
  ``mse_update_period`` iterations; its slope ``s`` sets ``B`` (grow when ``s > 0``, shrink
  otherwise, :func:`next_buffer_size`) and the exploration noise σ (:func:`adaptive_sigma`).

The emotional read-out (paper §1, "tracking emotions") is a valence in (−1, 1):
``tanh(−slope / valence_scale)``, positive while an error falls and negative while it rises,
for the system (the MSE slope) and for each goal (its buffer slope) – :func:`valence`.

Slopes are per buffer entry: the x values are 0, 1, …, n−1 (OC §5.1).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from pemj.config import MonitorConfig


def ols_slope(values: np.ndarray | list[float]) -> float:
    """Least-squares slope of ``values`` against their index 0..n−1; 0.0 for n < 2."""
    y = np.asarray(values, dtype=np.float64)
    n = y.size
    if n < 2:
        return 0.0
    x = np.arange(n, dtype=np.float64)
    x_centered = x - x.mean()
    return float(np.dot(x_centered, y - y.mean()) / np.dot(x_centered, x_centered))


def next_buffer_size(size: int, mse_slope: float, config: MonitorConfig) -> int:
    """Goal-buffer size after an MSE update: +1 if the MSE rises (s > 0), else −1, within bounds (OC §5.4)."""
    if mse_slope > 0:
        return min(size + 1, config.pe_buffer_max)
    return max(size - 1, config.pe_buffer_min)


def adaptive_sigma(mse_slope: float, config: MonitorConfig) -> float:
    """Exploration σ (normalised motor units) from the MSE slope: affine, clipped (OC §5.5).

    ``slope_at_sigma_min`` ↦ ``sigma_min`` and ``slope_at_sigma_max`` ↦ ``sigma_max``; slopes
    outside that interval are clipped to its ends. With the defaults a flat MSE (s = 0) gives
    σ ≈ 0.137, near the maximum, and only a descent steeper than 1e-3 per entry gives 0.01.
    """
    low, high = config.slope_at_sigma_min, config.slope_at_sigma_max
    fraction = (min(max(mse_slope, low), high) - low) / (high - low)
    return config.sigma_min + fraction * (config.sigma_max - config.sigma_min)


def valence(slope: float | np.ndarray, scale: float) -> float | np.ndarray:
    """Valence in (−1, 1) of an error trend: positive when the error falls (slope < 0)."""
    return np.tanh(-np.asarray(slope, dtype=np.float64) / scale)


class GoalErrorBuffers:
    """One FIFO of prediction errors per goal, all trimmed to a common maximum size B."""

    def __init__(self, n_goals: int, config: MonitorConfig) -> None:
        self.config = config
        self.buffers: list[deque[float]] = [deque() for _ in range(n_goals)]
        self.max_size = config.pe_buffer_initial

    def append(self, goal: int, error: float) -> None:
        """Add the error of ``goal`` and trim every buffer to the current size (OC §5.2)."""
        self.buffers[goal].append(float(error))
        self.trim()

    def resize(self, max_size: int) -> None:
        """Set B and trim every buffer to it, dropping the oldest entries."""
        self.max_size = max_size
        self.trim()

    def trim(self) -> None:
        for buffer in self.buffers:
            while len(buffer) > self.max_size:
                buffer.popleft()

    def slopes(self) -> np.ndarray:
        """Slope of each goal's buffer, (n_goals,) float64; 0 where it holds fewer than ``min_errors_for_slope``."""
        return np.array([ols_slope(buffer) if len(buffer) >= self.config.min_errors_for_slope else 0.0
                         for buffer in self.buffers])

    def lengths(self) -> np.ndarray:
        """Entries in each buffer, (n_goals,) int."""
        return np.array([len(buffer) for buffer in self.buffers])

    def state(self) -> dict[str, Any]:
        return {"buffers": [list(buffer) for buffer in self.buffers], "max_size": self.max_size}

    def restore(self, state: dict[str, Any]) -> None:
        self.buffers = [deque(values) for values in state["buffers"]]
        self.max_size = int(state["max_size"])


class MseMonitor:
    """The general level: a FIFO of forward-model MSEs, its slope, B and σ (OC §5.3–5.5)."""

    def __init__(self, config: MonitorConfig) -> None:
        self.config = config
        self.buffer: deque[float] = deque(maxlen=config.mse_buffer_size)
        self.slope = 0.0
        self.sigma = config.fixed_sigma if config.fixed_noise else config.sigma_initial
        self.updates = 0

    def update(self, forward_mse: float, buffer_size: int) -> int:
        """Append an MSE, recompute slope and σ, and return the next goal-buffer size B.

        The first update only fills the buffer: B keeps its initial value and σ its initial
        value, as in the authors' code (a slope needs two entries).
        """
        self.buffer.append(float(forward_mse))
        self.updates += 1
        if len(self.buffer) < 2:
            self.slope = 0.0
            return buffer_size
        self.slope = ols_slope(self.buffer)
        if not self.config.fixed_noise:
            self.sigma = adaptive_sigma(self.slope, self.config)
        return next_buffer_size(buffer_size, self.slope, self.config)

    def state(self) -> dict[str, Any]:
        return {"buffer": list(self.buffer), "slope": self.slope, "sigma": self.sigma, "updates": self.updates}

    def restore(self, state: dict[str, Any]) -> None:
        self.buffer = deque(state["buffer"], maxlen=self.config.mse_buffer_size)
        self.slope = float(state["slope"])
        self.sigma = float(state["sigma"])
        self.updates = int(state["updates"])


class GoalSelector:
    """Which goal to pursue, from the goal slopes (paper §2.7; OC §5.6).

    * With probability ``random_goal_probability`` (and at the very first call) a uniformly
      random goal is chosen and the dwell counter is reset.
    * The current goal is kept while it improves: slope < −``switch_threshold``.
    * Otherwise it is kept for ``min_dwell`` non-improving iterations (counted since it was
      chosen); on the next one the selector switches to the other goal with the steepest
      negative slope, or, if no other goal has a negative slope, to a random other goal.

    ``authors_switch_bug`` reproduces the authors' ranking bug (OC §10.6): the candidate at
    rank i is accepted if the slope of goal *i* (not of the candidate) is negative, so the
    selector can jump to a goal whose own slope is ≥ 0. The authors' random fallback may also
    return the current goal; pemj's, like the paper ("switches to a different goal"), does not.
    """

    def __init__(self, n_goals: int, config: MonitorConfig, rng: np.random.Generator) -> None:
        self.n_goals = n_goals
        self.config = config
        self.rng = rng
        self.current: int | None = None
        self.dwell = 0

    def select(self, slopes: np.ndarray) -> int:
        """Return the goal for this iteration, given every goal's current slope (n_goals,)."""
        draw = self.rng.random()
        if self.current is None or draw < self.config.random_goal_probability:
            return self._choose(int(self.rng.integers(self.n_goals)))
        if slopes[self.current] < -self.config.switch_threshold:
            return self.current
        if self.dwell < self.config.min_dwell:
            self.dwell += 1
            return self.current
        return self._choose(self._switch_target(slopes))

    def _switch_target(self, slopes: np.ndarray) -> int:
        """The other goal with the steepest negative slope, else a random one."""
        ranking = np.argsort(slopes, kind="stable")
        if self.config.authors_switch_bug:
            for position, candidate in enumerate(ranking):
                if candidate != self.current and slopes[position] < 0:
                    return int(candidate)
            return int(self.rng.integers(self.n_goals))
        for candidate in ranking:
            if candidate != self.current and slopes[candidate] < 0:
                return int(candidate)
        others = [goal for goal in range(self.n_goals) if goal != self.current]
        return int(others[self.rng.integers(len(others))])

    def _choose(self, goal: int) -> int:
        self.current = goal
        self.dwell = 0
        return goal

    def state(self) -> dict[str, Any]:
        return {"current": self.current, "dwell": self.dwell, "rng": self.rng.bit_generator.state}

    def restore(self, state: dict[str, Any]) -> None:
        self.current = state["current"]
        self.dwell = int(state["dwell"])
        self.rng.bit_generator.state = state["rng"]
