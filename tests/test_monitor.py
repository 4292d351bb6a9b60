"""Every rule of the monitor on hand-made error sequences (paper §2.5–2.7; OC §5)."""

import dataclasses

import numpy as np
import pytest

from pemj.config import MonitorConfig
from pemj.monitor import (GoalErrorBuffers, GoalSelector, MseMonitor, adaptive_sigma, next_buffer_size,
                          ols_slope, valence)

CONFIG = MonitorConfig()


class ScriptedRng:
    """A stand-in generator whose draws are given in advance: random() and integers(n)."""

    def __init__(self, randoms=(), integers=()):
        self.randoms = list(randoms)
        self.ints = list(integers)
        self.bit_generator = type("BitGen", (), {"state": {}})()

    def random(self):
        return self.randoms.pop(0) if self.randoms else 0.5

    def integers(self, n):
        value = self.ints.pop(0)
        assert 0 <= value < n
        return value


# --- slope -------------------------------------------------------------------------------------

def test_slope_of_a_line_is_its_gradient():
    assert ols_slope([3.0, 2.5, 2.0, 1.5]) == pytest.approx(-0.5)
    assert ols_slope(np.arange(10) * 2e-4 + 1.0) == pytest.approx(2e-4)


def test_slope_matches_numpy_polyfit_on_noise():
    values = np.random.default_rng(1).normal(size=37)
    assert ols_slope(values) == pytest.approx(np.polyfit(np.arange(37), values, 1)[0])


def test_slope_of_fewer_than_two_values_is_zero():
    assert ols_slope([]) == 0.0
    assert ols_slope([4.2]) == 0.0


# --- goal buffers --------------------------------------------------------------------------------

def test_goal_slope_needs_more_than_four_errors_by_default():
    buffers = GoalErrorBuffers(9, CONFIG)
    for error in [1.0, 0.9, 0.8, 0.7]:
        buffers.append(2, error)
    assert buffers.slopes()[2] == 0.0, "paper: a regression only with more than four errors"
    buffers.append(2, 0.6)
    assert buffers.slopes()[2] == pytest.approx(-0.1)


def test_authors_threshold_of_four_errors():
    buffers = GoalErrorBuffers(9, dataclasses.replace(CONFIG, min_errors_for_slope=4))
    for error in [1.0, 0.9, 0.8, 0.7]:
        buffers.append(0, error)
    assert buffers.slopes()[0] == pytest.approx(-0.1)


def test_buffers_are_fifo_of_size_b_and_shrinking_trims_all_goals():
    buffers = GoalErrorBuffers(3, CONFIG)
    for i in range(15):
        buffers.append(0, float(i))
        buffers.append(1, float(-i))
    assert list(buffers.lengths()) == [10, 10, 0]
    assert list(buffers.buffers[0]) == [float(i) for i in range(5, 15)], "oldest entries dropped first"
    buffers.resize(7)
    assert list(buffers.lengths()) == [7, 7, 0]
    assert list(buffers.buffers[1])[0] == -8.0


def test_stale_slopes_change_only_when_trimmed():
    buffers = GoalErrorBuffers(2, CONFIG)
    for error in [5, 1, 1, 1, 1, 1, 1]:
        buffers.append(0, float(error))
    before = buffers.slopes()[0]
    for _ in range(5):
        buffers.append(1, 1.0)
    assert buffers.slopes()[0] == before
    buffers.resize(5)
    assert buffers.slopes()[0] == 0.0, "the outlier 5 fell out of the window"


# --- buffer size B ------------------------------------------------------------------------------------

def test_buffer_grows_on_rising_mse_and_shrinks_otherwise():
    assert next_buffer_size(10, 1e-6, CONFIG) == 11
    assert next_buffer_size(20, 0.0, CONFIG) == 19, "a zero slope shrinks (OC §5.4)"
    assert next_buffer_size(20, -1.0, CONFIG) == 19


def test_buffer_size_stays_in_bounds():
    assert next_buffer_size(50, 1.0, CONFIG) == 50
    assert next_buffer_size(10, -1.0, CONFIG) == 10


# --- sigma map -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("slope, sigma", [(-0.0005, 0.07363636), (0.0, 0.13727273), (5e-5, 0.14363636)])
def test_sigma_map_matches_the_authors_table(slope, sigma):
    assert adaptive_sigma(slope, CONFIG) == pytest.approx(sigma, abs=1e-7)


def test_sigma_is_clipped_at_both_ends():
    assert adaptive_sigma(-1.0, CONFIG) == pytest.approx(0.01)
    assert adaptive_sigma(-0.001, CONFIG) == pytest.approx(0.01)
    assert adaptive_sigma(0.0001, CONFIG) == pytest.approx(0.15)
    assert adaptive_sigma(3.0, CONFIG) == pytest.approx(0.15)


def test_sigma_is_monotone_in_the_slope():
    slopes = np.linspace(-0.002, 0.0005, 200)
    sigmas = [adaptive_sigma(s, CONFIG) for s in slopes]
    assert np.all(np.diff(sigmas) >= 0)


# --- MSE monitor -------------------------------------------------------------------------------------------

def test_mse_monitor_first_update_keeps_initial_sigma_and_size():
    monitor = MseMonitor(CONFIG)
    assert monitor.sigma == 0.15
    assert monitor.update(3.0, 10) == 10
    assert monitor.sigma == 0.15 and monitor.slope == 0.0


def test_mse_monitor_falling_mse_lowers_sigma_and_shrinks_b():
    monitor = MseMonitor(CONFIG)
    size = 20
    for mse in [3.0, 2.9, 2.8]:
        size = monitor.update(mse, size)
    assert monitor.slope == pytest.approx(-0.1)
    assert monitor.sigma == pytest.approx(0.01)
    assert size == 18


def test_mse_monitor_rising_mse_raises_sigma_and_grows_b():
    monitor = MseMonitor(CONFIG)
    size = 10
    for mse in [1.0, 1.001, 1.002]:
        size = monitor.update(mse, size)
    assert monitor.sigma == pytest.approx(0.15)
    assert size == 12


def test_mse_buffer_holds_the_last_ten():
    monitor = MseMonitor(CONFIG)
    for mse in [100.0] + [1.0] * 10:
        monitor.update(mse, 10)
    assert len(monitor.buffer) == 10 and monitor.slope == 0.0


def test_fixed_noise_never_changes_sigma():
    monitor = MseMonitor(dataclasses.replace(CONFIG, fixed_noise=True))
    for mse in [3.0, 1.0, 5.0]:
        monitor.update(mse, 10)
    assert monitor.sigma == 0.05


# --- valence ------------------------------------------------------------------------------------------------

def test_valence_is_positive_when_error_falls():
    assert valence(-0.002, 0.001) > 0.9
    assert valence(0.002, 0.001) < -0.9
    assert valence(0.0, 0.001) == 0.0


# --- goal selection -------------------------------------------------------------------------------------------

def test_first_selection_is_random():
    selector = GoalSelector(9, CONFIG, ScriptedRng(randoms=[0.5], integers=[4]))
    assert selector.select(np.zeros(9)) == 4


def test_keeps_an_improving_goal_without_counting_dwell():
    selector = GoalSelector(9, CONFIG, ScriptedRng(integers=[2]))
    selector.select(np.zeros(9))
    slopes = np.zeros(9)
    slopes[2] = -0.002
    slopes[5] = -0.5
    for _ in range(200):
        assert selector.select(slopes) == 2, "a goal that improves faster than the threshold is kept"
    assert selector.dwell == 0


def test_slow_improvement_below_threshold_counts_as_not_improving():
    selector = GoalSelector(9, CONFIG, ScriptedRng(integers=[2]))
    selector.select(np.zeros(9))
    slopes = np.zeros(9)
    slopes[2] = -0.0005
    selector.select(slopes)
    assert selector.dwell == 1


def test_minimum_dwell_then_switch_to_steepest_other_goal():
    selector = GoalSelector(9, CONFIG, ScriptedRng(integers=[0]))
    selector.select(np.zeros(9))
    slopes = np.array([0.01, -0.002, -0.03, 0.0, -0.01, 0.0, 0.0, 0.0, 0.0])
    for _ in range(CONFIG.min_dwell):
        assert selector.select(slopes) == 0
    assert selector.select(slopes) == 2, "switch on the 51st non-improving iteration, to the steepest"
    assert selector.dwell == 0


def test_switch_never_returns_the_current_goal_even_if_steepest():
    selector = GoalSelector(9, CONFIG, ScriptedRng(integers=[3]))
    selector.select(np.zeros(9))
    slopes = np.zeros(9)
    slopes[3] = -0.0009
    slopes[7] = -0.0001
    for _ in range(CONFIG.min_dwell):
        selector.select(slopes)
    assert selector.select(slopes) == 7


def test_switch_with_no_descending_goal_picks_a_random_other_goal():
    selector = GoalSelector(9, CONFIG, ScriptedRng(integers=[3, 3]))
    selector.select(np.zeros(9))
    for _ in range(CONFIG.min_dwell):
        selector.select(np.zeros(9))
    assert selector.select(np.zeros(9)) == 4, "index 3 among the others [0,1,2,4,...] is goal 4"


def test_random_goal_with_one_percent():
    rng = ScriptedRng(randoms=[0.5, 0.5, 0.009], integers=[1, 6])
    selector = GoalSelector(9, CONFIG, rng)
    slopes = np.zeros(9)
    slopes[1] = -1.0
    assert selector.select(slopes) == 1
    assert selector.select(slopes) == 1
    assert selector.select(slopes) == 6, "a draw below 0.01 picks a random goal"


def test_random_goal_rate_is_one_percent_on_a_real_generator():
    selector = GoalSelector(9, CONFIG, np.random.default_rng(0))
    slopes = np.full(9, -1.0)
    selector.select(slopes)
    switches = 0
    previous = selector.current
    for _ in range(20000):
        goal = selector.select(slopes)
        switches += goal != previous
        previous = goal
    assert 0.006 < switches / 20000 < 0.0095, "1 % random draws, 8 in 9 of which change the goal"


def test_authors_switch_bug_can_jump_to_a_non_descending_goal():
    slopes = np.array([-0.002, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5])
    slopes_current = slopes.copy()

    def run(bug):
        config = dataclasses.replace(CONFIG, authors_switch_bug=bug)
        selector = GoalSelector(9, config, ScriptedRng(integers=[8, 0]))
        selector.select(slopes_current)
        for _ in range(CONFIG.min_dwell):
            selector.select(slopes_current)
        return selector.select(slopes_current)

    assert run(bug=False) == 0, "goal 0 is the only one descending"
    # Ranking is [0, 1, ..., 7, 8]; at position 0 the candidate is goal 0 ≠ 8 and slopes[0] < 0 → 0.
    assert run(bug=True) == 0
    slopes_current = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.002, 0.0, 0.5])
    # Correct rule: goal 6. Buggy rule: ranking [6, 0, 1, ...]; position 0 tests slopes[0] = 0 (not < 0),
    # position 1 candidate 0 tests slopes[1] = 0, ... no position i < 8 has slopes[i] < 0 except i = 6,
    # where the candidate is goal 5 (slope 0): the bug switches to a goal that is not descending.
    assert run(bug=False) == 6
    assert run(bug=True) == 5


def test_selector_state_round_trip_continues_identically():
    a = GoalSelector(9, CONFIG, np.random.default_rng(3))
    slopes = np.random.default_rng(4).normal(scale=1e-3, size=(300, 9))
    for row in slopes[:100]:
        a.select(row)
    state = a.state()
    b = GoalSelector(9, CONFIG, np.random.default_rng(99))
    b.restore(state)
    assert [a.select(row) for row in slopes[100:]] == [b.select(row) for row in slopes[100:]]
