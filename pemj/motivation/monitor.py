"""Multi-level monitoring of prediction-error dynamics (paper §2.5–2.7; AC §6). numpy only.

Two levels are tracked:

* **goal level** – one FIFO buffer of prediction errors per goal, of common maximum size
  ``B``; the least-squares slope of each buffer is that goal's learning progress. These
  slopes drive goal selection (:class:`GoalSelector`).
* **general level** – a FIFO of the forward model's test-set MSE, appended every
  ``mse_update_period`` iterations; its slope ``s`` sets ``B`` (grow when ``s > 0``, shrink
  otherwise, :func:`next_buffer_size`) and the exploration noise σ (:func:`adaptive_sigma`).

The emotional read-out (paper §1, "tracking emotions") is a valence in (−1, 1):
``tanh(−slope / scale)``, positive while an error falls and negative while it rises, for the
system (the MSE slope) and for each goal (its buffer slope) – :func:`valence`; slope and scale
are in the active threshold units (:func:`valence_scale`).

Slopes are per buffer entry: the x values are 0, 1, …, n−1 (AC §6.1).

**Threshold units** (``monitor.threshold_units``). The σ map, the goal switch and valence read a
*scaled* slope, compared with thresholds in the same units (:func:`sigma_window`,
:func:`switch_threshold`, :func:`valence_scale`):

* ``absolute`` – the raw slope, error per buffer entry, against the authors' constants, set on
  their own error scale (AC §6.5–6.6). The scaled slope *is* the raw slope, bit for bit.
* ``slope_noise`` – the slope over its own OLS standard error: the t statistic of the buffer's
  trend (:func:`ols_t_statistic`), unitless; invariant to the error's scale and offset.
* ``initial_mse`` – the slope over a reference fixed once per run (:func:`relative_slope`): the
  first MSE-buffer entry for the MSE, the run's first goal error for every goal buffer; a
  fraction of the initial error per entry, invariant to the error's scale only.

The goal-buffer size B follows the sign of the raw slope in every unit (a sign has no scale).
"""

from __future__ import annotations

from collections import deque
from typing import Any, Callable, Protocol

import numpy as np

from pemj.common.config import MonitorConfig
from pemj.common.errors import PemjError


def ols_slope(values: np.ndarray | list[float]) -> float:
    """Least-squares slope of ``values`` against their index 0..n−1; 0.0 for n < 2."""
    y = np.asarray(values, dtype=np.float64)
    n = y.size
    if n < 2:
        return 0.0
    x = np.arange(n, dtype=np.float64)
    x_centered = x - x.mean()
    return float(np.dot(x_centered, y - y.mean()) / np.dot(x_centered, x_centered))


THRESHOLD_UNITS = ("absolute", "slope_noise", "initial_mse")
"""The values of ``monitor.threshold_units`` (see the module docstring)."""

EXACT_FIT_RESIDUAL = 1e-20
"""A fit whose residual sum of squares is at most this fraction of Σ(y − ȳ)² counts as exact
(R² = 1 up to float64 rounding): its t statistic is ±inf."""


def ols_t_statistic(values: np.ndarray | list[float]) -> float:
    """t statistic of the least-squares slope of ``values`` against their index 0..n−1.

    t = b / SE(b), SE(b) = sqrt(RSS / (n − 2) / Σ(x − x̄)²): unitless, in (−inf, inf), the same for
    ``a + c·values`` whatever a and c > 0. Defined cases without noise estimate:

    * n < 3 (no residual degree of freedom): 0.0, the trend counts as flat;
    * a constant sequence: 0.0;
    * points on a line (RSS ≤ :data:`EXACT_FIT_RESIDUAL` · Σ(y − ȳ)²): ±inf, the slope's sign.
    """
    y = np.asarray(values, dtype=np.float64)
    n = y.size
    if n < 3:
        return 0.0
    x_centered = np.arange(n, dtype=np.float64) - (n - 1) / 2.0
    sxx = float(np.dot(x_centered, x_centered))
    y_centered = y - y.mean()
    slope = float(np.dot(x_centered, y_centered)) / sxx
    syy = float(np.dot(y_centered, y_centered))
    if slope == 0.0 or syy == 0.0:
        return 0.0
    residual = y_centered - slope * x_centered
    rss = float(np.dot(residual, residual))
    if rss <= EXACT_FIT_RESIDUAL * syy:
        return float(np.copysign(np.inf, slope))
    return slope / float(np.sqrt(rss / (n - 2) / sxx))


def relative_slope(slope: float, reference: float | None) -> float:
    """``slope / reference``: a slope per entry as a fraction of a reference error (e.g. the first MSE).

    Unitless; 0.0 when there is no usable reference yet (None, ≤ 0 or not finite), so the trend
    counts as flat.
    """
    if reference is None or not np.isfinite(reference) or reference <= 0.0:
        return 0.0
    return slope / reference


def scaled_slope(values: np.ndarray | list[float], units: str, reference: float | None = None,
                 slope: float | None = None) -> float:
    """The slope of ``values`` in ``units`` (:data:`THRESHOLD_UNITS`), as the thresholds read it.

    ``absolute``: :func:`ols_slope`; ``slope_noise``: :func:`ols_t_statistic`; ``initial_mse``:
    :func:`relative_slope` of the OLS slope over ``reference``. ``slope``, if given, is the
    already computed OLS slope of ``values`` (saves recomputing it).
    """
    if units == "slope_noise":
        return ols_t_statistic(values)
    raw = ols_slope(values) if slope is None else slope
    if units == "absolute":
        return raw
    if units == "initial_mse":
        return relative_slope(raw, reference)
    raise ValueError(f"unknown threshold units {units!r}; expected one of {', '.join(THRESHOLD_UNITS)}")


THRESHOLD_KEYS: dict[str, dict[str, str]] = {
    "absolute": {"sigma_min": "slope_at_sigma_min", "sigma_max": "slope_at_sigma_max",
                 "switch": "switch_threshold", "valence": "valence_scale"},
    "slope_noise": {"sigma_min": "t_at_sigma_min", "sigma_max": "t_at_sigma_max",
                    "switch": "switch_t", "valence": "valence_t_scale"},
    "initial_mse": {"sigma_min": "fraction_at_sigma_min", "sigma_max": "fraction_at_sigma_max",
                    "switch": "switch_fraction", "valence": "valence_fraction_scale"},
}
"""For each threshold unit, the :class:`MonitorConfig` keys that hold its σ window, switch and valence scale."""


def _threshold(config: MonitorConfig, role: str) -> float:
    return getattr(config, THRESHOLD_KEYS[config.threshold_units][role])


def sigma_window(config: MonitorConfig) -> tuple[float, float]:
    """The scaled MSE slopes mapped to ``sigma_min`` and ``sigma_max``, in the active units."""
    return _threshold(config, "sigma_min"), _threshold(config, "sigma_max")


def switch_threshold(config: MonitorConfig) -> float:
    """A goal is kept while its scaled slope is below −this (active units; ≥ 0)."""
    return _threshold(config, "switch")


def valence_scale(config: MonitorConfig) -> float:
    """Scaled slope at which valence reaches ±tanh(1) ≈ ±0.76, in the active units (> 0)."""
    return _threshold(config, "valence")


def next_buffer_size(size: int, mse_slope: float, config: MonitorConfig) -> int:
    """Goal-buffer size after an MSE update: +1 if the MSE rises (s > 0), else −1, within bounds (AC §6.4)."""
    if mse_slope > 0:
        return min(size + 1, config.pe_buffer_max)
    return max(size - 1, config.pe_buffer_min)


def adaptive_sigma(mse_slope: float, config: MonitorConfig) -> float:
    """Exploration σ (normalised motor units) from the scaled MSE slope: affine, clipped (AC §6.5).

    The ends of :func:`sigma_window` map to ``sigma_min`` and ``sigma_max``; slopes outside are
    clipped to them (±inf included). ``mse_slope`` is in the active units. In absolute units with
    the defaults a flat MSE (s = 0) gives σ ≈ 0.137, near the maximum, and only a descent steeper
    than 1e-3 per entry gives 0.01; the scale-free defaults keep σ(0) ≈ 0.137.
    """
    low, high = sigma_window(config)
    fraction = (min(max(mse_slope, low), high) - low) / (high - low)
    return config.sigma_min + fraction * (config.sigma_max - config.sigma_min)


def valence(slope: float | np.ndarray, scale: float) -> float | np.ndarray:
    """Valence in (−1, 1) of an error trend: positive when the error falls (slope < 0).

    ``slope`` and ``scale`` share units (e.g. the scaled slope and :func:`valence_scale`); ±inf gives ∓1.
    """
    return np.tanh(-np.asarray(slope, dtype=np.float64) / scale)


class GoalErrorBuffers:
    """One FIFO of prediction errors per goal, all trimmed to a common maximum size B.

    ``reference`` is the run's first goal error (any goal), the unit of ``initial_mse`` goal
    slopes: one reference per run, like the initial MSE. Each goal's own first error would not
    do: goals are first visited at different stages of learning (first errors 0.23–1.95 in the
    committed grid), so a late goal's trend would read up to 8× steeper.
    """

    def __init__(self, n_goals: int, config: MonitorConfig) -> None:
        self.config = config
        self.buffers: list[deque[float]] = [deque() for _ in range(n_goals)]
        self.max_size = config.pe_buffer_initial
        self.reference: float | None = None

    def append(self, goal: int, error: float) -> None:
        """Add the error of ``goal`` and trim every buffer to the current size (AC §6.2)."""
        self.buffers[goal].append(float(error))
        if self.reference is None:
            self.reference = float(error)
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

    def scaled_slopes(self) -> np.ndarray:
        """Each goal's slope in the active threshold units, (n_goals,) float64; 0 where too few errors.

        In absolute units this equals :meth:`slopes` exactly. These are what :class:`GoalSelector` reads.
        """
        units = self.config.threshold_units
        if units == "absolute":
            return self.slopes()
        return np.array([scaled_slope(buffer, units, self.reference)
                         if len(buffer) >= self.config.min_errors_for_slope else 0.0
                         for buffer in self.buffers])

    def lengths(self) -> np.ndarray:
        """Entries in each buffer, (n_goals,) int."""
        return np.array([len(buffer) for buffer in self.buffers])

    def state(self) -> dict[str, Any]:
        return {"buffers": [list(buffer) for buffer in self.buffers], "max_size": self.max_size,
                "reference": self.reference}

    def restore(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state`; a state from before threshold units (no reference) only where unneeded."""
        self.buffers = [deque(values) for values in state["buffers"]]
        self.max_size = int(state["max_size"])
        if "reference" not in state and self.config.threshold_units == "initial_mse" and any(self.buffers):
            raise PemjError("this checkpoint predates monitor.threshold_units and has no first goal error; "
                            "resume it with monitor.threshold_units=absolute")
        self.reference = state.get("reference")


class MseMonitor:
    """The general level: a FIFO of forward-model MSEs, its slope, B and σ (AC §6.3–6.5).

    ``slope`` is the raw OLS slope (MSE per entry), ``scaled_slope`` the same trend in the active
    threshold units, which σ follows; ``reference`` is the first MSE appended (``initial_mse``).
    """

    def __init__(self, config: MonitorConfig) -> None:
        self.config = config
        self.buffer: deque[float] = deque(maxlen=config.mse_buffer_size)
        self.slope = 0.0
        self.scaled_slope = 0.0
        self.reference: float | None = None
        self.sigma = config.fixed_sigma if config.fixed_noise else config.sigma_initial
        self.updates = 0

    def update(self, forward_mse: float, buffer_size: int) -> int:
        """Append an MSE, recompute slope and σ, and return the next goal-buffer size B.

        The first update only fills the buffer: B keeps its initial value and σ its initial
        value, as in the authors' code (a slope needs two entries). B follows the raw slope's sign.
        """
        self.buffer.append(float(forward_mse))
        if self.reference is None:
            self.reference = float(forward_mse)
        self.updates += 1
        if len(self.buffer) < 2:
            self.slope = 0.0
            self.scaled_slope = 0.0
            return buffer_size
        self.slope = ols_slope(self.buffer)
        self.scaled_slope = scaled_slope(self.buffer, self.config.threshold_units, self.reference, self.slope)
        if not self.config.fixed_noise:
            self.sigma = adaptive_sigma(self.scaled_slope, self.config)
        return next_buffer_size(buffer_size, self.slope, self.config)

    def state(self) -> dict[str, Any]:
        return {"buffer": list(self.buffer), "slope": self.slope, "sigma": self.sigma, "updates": self.updates,
                "scaled_slope": self.scaled_slope, "reference": self.reference}

    def restore(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state`; a state from before threshold units restores in absolute units only."""
        self.buffer = deque(state["buffer"], maxlen=self.config.mse_buffer_size)
        self.slope = float(state["slope"])
        self.sigma = float(state["sigma"])
        self.updates = int(state["updates"])
        if "scaled_slope" not in state and self.config.threshold_units != "absolute":
            raise PemjError("this checkpoint predates monitor.threshold_units; "
                            "resume it with monitor.threshold_units=absolute")
        self.scaled_slope = float(state.get("scaled_slope", self.slope))
        self.reference = state.get("reference")


class GoalSelector:
    """Which goal to pursue, from the goal slopes (paper §2.7; AC §6.6).

    * With probability ``random_goal_probability`` (and at the very first call) a uniformly
      random goal is chosen and the dwell counter is reset.
    * The current goal is kept while it improves: scaled slope < −:func:`switch_threshold`
      (``switch_threshold`` in absolute units, ``switch_t`` or ``switch_fraction`` otherwise).
    * Otherwise it is kept for ``min_dwell`` non-improving iterations (counted since it was
      chosen); on the next one the selector switches to the other goal with the steepest
      negative slope, or, if no other goal has a negative slope, to a random other goal.

    ``authors_switch_bug`` reproduces the authors' ranking bug (AC §6.6): the candidate at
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
        """Return the goal for this iteration, given every goal's current slope (n_goals,), in the
        active threshold units (:meth:`GoalErrorBuffers.scaled_slopes`); the ranking uses them too."""
        draw = self.rng.random()
        if self.current is None or draw < self.config.random_goal_probability:
            return self._choose(int(self.rng.integers(self.n_goals)))
        if slopes[self.current] < -switch_threshold(self.config):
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


class GoalSelection(Protocol):
    """What the loop asks of a goal-selection rule (:class:`GoalSelector` is the paper's).

    ``select(slopes)`` gets every goal's current slope, (n_goals,) float64, in the active threshold
    units (:meth:`GoalErrorBuffers.scaled_slopes`; 0 while a goal's buffer holds fewer than
    ``min_errors_for_slope`` errors; lower = the goal's error falls faster) and returns the goal
    index 0..n_goals−1 for this iteration. ``state()`` returns what a checkpoint must keep (dicts,
    lists, numpy arrays, scalars, strings, None: what :meth:`pemj.experiment.runlog.RunLog.save_checkpoint`
    stores) and ``restore(state)`` takes it back, so that a resumed run goes on bit for bit. Two optional
    members, ``observe(goal, error)`` and ``wants_current_errors``, are described in :mod:`pemj.motivation.selection`.
    """

    def select(self, slopes: np.ndarray) -> int: ...

    def state(self) -> dict[str, Any]: ...

    def restore(self, state: dict[str, Any]) -> None: ...


GoalSelectorFactory = Callable[[int, MonitorConfig, np.random.Generator], GoalSelection]
"""``factory(n_goals, monitor_config, rng) -> GoalSelection``: how the loop builds its rule, with the run's
``goals`` random stream (:class:`GoalSelector` itself is the default factory)."""
