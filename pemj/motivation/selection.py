"""The field's standard exploration baselines as goal-selection and command rules of pemj's loop (numpy only).

Each baseline changes only how a command is chosen; the world, CAE, models, memory, training and test set
are the paper's (docs/baselines.md). ``selection.goal_rule`` names the goal rule and ``selection.command_rule``
the command rule (:class:`pemj.common.config.SelectionConfig`):

* ``paper`` / ``paper``: the paper's architecture (:class:`pemj.motivation.monitor.GoalSelector`, the inverse model's
  command plus the monitor's noise, ``run.greedy_probability`` uniform commands).
* ``random`` (**random goal babbling**): a goal drawn uniformly from the goal SOM's goals at each switch,
  every ``monitor.min_dwell`` + 1 iterations (the paper's dwell), no prediction-error dynamics
  (:class:`RandomGoalSelector`).
* ``learning_progress`` (**learning-progress goal selection**, explauto's discretised progress interest
  model): each goal's competence progress over a window of its last goal errors, a goal drawn with
  probability rising with it, plus ε uniform goals (:class:`LearningProgressSelector`).
* ``prediction_error`` (**curiosity by prediction error**): the goal whose current goal error is largest
  (:class:`PredictionErrorSelector`).
* command rule ``random_motor`` (**random motor babbling**): every command uniform in the motor space; no
  goal is pursued and no monitor is in control.

Beyond :class:`pemj.motivation.monitor.GoalSelection`'s ``select``/``state``/``restore``, a rule may have two optional
members, which the loop honours (and a user's own rule may use):

* ``observe(goal, error)``: called after every iteration with the goal pursued and its goal error
  ‖goal code − F(I(goal code))‖ (code units, ≥ 0), or None when the command was a random one;
* ``wants_current_errors = True``: ``select(slopes, current_errors=errors)`` then also gets every goal's
  current goal error, (n_goals,) float64, measured with the models as they are before the iteration's command.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from pemj.common.config import GOAL_RULES, Config, MonitorConfig, SelectionConfig
from pemj.common.errors import PemjError
from pemj.motivation.monitor import GoalSelection, GoalSelector, GoalSelectorFactory


class DwellSelector:
    """A goal held for ``monitor.min_dwell`` + 1 iterations, then chosen again by :meth:`choose`.

    The paper's rule keeps a goal that does not improve for ``min_dwell`` iterations after the one that chose
    it and switches on the next (:class:`pemj.motivation.monitor.GoalSelector`), so a goal lasts min_dwell + 1
    iterations: the baselines hold every choice that long, so that only the choice differs.
    """

    def __init__(self, n_goals: int, config: MonitorConfig, rng: np.random.Generator) -> None:
        self.n_goals = n_goals
        self.config = config
        self.rng = rng
        self.current: int | None = None
        self.held = 0

    def select(self, slopes: np.ndarray, current_errors: np.ndarray | None = None) -> int:
        """This iteration's goal; ``slopes`` (n_goals,) are not read (no prediction-error dynamics)."""
        if self.current is None or self.held >= self.config.min_dwell:
            self.current = self.choose(current_errors)
            self.held = 0
        else:
            self.held += 1
        return self.current

    def choose(self, current_errors: np.ndarray | None) -> int:
        raise NotImplementedError

    def state(self) -> dict[str, Any]:
        return {"current": self.current, "held": self.held, "rng": self.rng.bit_generator.state}

    def restore(self, state: dict[str, Any]) -> None:
        self.current = state["current"]
        self.held = int(state["held"])
        self.rng.bit_generator.state = state["rng"]


class RandomGoalSelector(DwellSelector):
    """Random goal babbling: every goal equally likely at each switch (the current one included)."""

    def choose(self, current_errors: np.ndarray | None) -> int:
        return int(self.rng.integers(self.n_goals))


class PredictionErrorSelector(DwellSelector):
    """Curiosity by prediction error: at each switch, the goal whose current goal error is largest (the lowest
    index among equals); the current goal may be chosen again."""

    wants_current_errors = True

    def choose(self, current_errors: np.ndarray | None) -> int:
        if current_errors is None:
            raise PemjError("the prediction_error goal rule needs every goal's current error; the loop gives it")
        return int(np.argmax(current_errors))


class LearningProgressSelector(DwellSelector):
    """Learning-progress goal selection after explauto's discretised progress interest model
    (``explauto.interest_model.discrete_progress``), one cell per goal of the SOM.

    Each goal keeps a window of its last ``W`` = ``selection.progress_window`` competences c = −e / e₀, with e
    a goal error when that goal was pursued (code units) and e₀ the run's first goal error; a window starts
    full of c = −1 (explauto starts each cell at the lowest competence), so a goal's first visits show
    progress. The progress of a goal is |cov(t, c)| over its window (t = 0..W−1, sample covariance, as
    explauto's), and at each switch a goal is drawn with probability ∝ exp(T · (p_g − max p)), T =
    ``selection.progress_temperature``, or, with probability ε = ``selection.progress_epsilon``, uniformly.
    """

    def __init__(self, n_goals: int, config: MonitorConfig, rng: np.random.Generator,
                 selection: SelectionConfig) -> None:
        super().__init__(n_goals, config, rng)
        self.selection = selection
        self.reference: float | None = None
        self.windows: list[deque[float]] = [self._fresh_window() for _ in range(n_goals)]

    def _fresh_window(self) -> deque[float]:
        return deque([-1.0] * self.selection.progress_window, maxlen=self.selection.progress_window)

    def observe(self, goal: int, error: float | None) -> None:
        """Append the competence of ``error`` to ``goal``'s window (a random command's None is skipped)."""
        if error is None:
            return
        if self.reference is None:
            self.reference = error if error > 0.0 else 1.0
        self.windows[goal].append(-error / self.reference)

    def progress(self) -> np.ndarray:
        """|cov(t, c)| of each goal's window, (n_goals,) float64, ≥ 0."""
        window = self.selection.progress_window
        if window < 2:
            return np.zeros(self.n_goals)
        t = np.arange(window, dtype=np.float64) - (window - 1) / 2.0
        values = np.array([list(w) for w in self.windows], dtype=np.float64)
        centred = values - values.mean(axis=1, keepdims=True)
        return np.abs(centred @ t) / (window - 1)

    def choose(self, current_errors: np.ndarray | None) -> int:
        draw = self.rng.random()
        if draw < self.selection.progress_epsilon:
            return int(self.rng.integers(self.n_goals))
        progress = self.progress()
        weights = np.exp(self.selection.progress_temperature * (progress - progress.max()))
        return int(self.rng.choice(self.n_goals, p=weights / weights.sum()))

    def state(self) -> dict[str, Any]:
        return {**super().state(), "reference": self.reference, "windows": [list(w) for w in self.windows]}

    def restore(self, state: dict[str, Any]) -> None:
        super().restore(state)
        self.reference = state["reference"]
        self.windows = [deque(values, maxlen=self.selection.progress_window) for values in state["windows"]]


def goal_selector_factory(config: Config) -> GoalSelectorFactory:
    """The factory of ``selection.goal_rule``'s rule, ``factory(n_goals, monitor_config, rng)``."""
    rule = config.selection.goal_rule
    if rule == "paper":
        return GoalSelector
    if rule == "random":
        return RandomGoalSelector
    if rule == "prediction_error":
        return PredictionErrorSelector
    if rule == "learning_progress":
        selection = config.selection

        def learning_progress(n_goals: int, monitor: MonitorConfig, rng: np.random.Generator) -> GoalSelection:
            return LearningProgressSelector(n_goals, monitor, rng, selection)

        return learning_progress
    raise PemjError(f"selection.goal_rule must be one of {', '.join(GOAL_RULES)}, not {rule!r}")


def wants_current_errors(selector: Any) -> bool:
    """Whether ``selector`` asks for every goal's current error at each selection (the module docstring)."""
    return bool(getattr(selector, "wants_current_errors", False))


def observer(selector: Any) -> Any:
    """``selector.observe`` when the rule has one, else None."""
    observe = getattr(selector, "observe", None)
    return observe if callable(observe) else None
