"""Every rule of the monitor on hand-made error sequences (paper §2.5–2.7; AC §6)."""

import dataclasses

import numpy as np
import pytest

from pemj.common.config import MonitorConfig
from pemj.common.errors import PemjError
from pemj.motivation.monitor import (GoalErrorBuffers, GoalSelector, MseMonitor, adaptive_sigma, next_buffer_size,
                          ols_slope, ols_t_statistic, relative_slope, scaled_slope, sigma_window,
                          switch_threshold, valence, valence_scale)

CONFIG = dataclasses.replace(MonitorConfig(), threshold_units="absolute")
"""The authors' absolute constants: most tests below check the authors' numbers (AC §6)."""
ABSOLUTE = CONFIG
SLOPE_NOISE = dataclasses.replace(CONFIG, threshold_units="slope_noise")
INITIAL_MSE = dataclasses.replace(CONFIG, threshold_units="initial_mse")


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
    assert next_buffer_size(20, 0.0, CONFIG) == 19, "a zero slope shrinks (AC §6.4)"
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


# --- threshold units ---------------------------------------------------------------------------------------

# Residuals orthogonal to 1 and to x − x̄ (x = 0..4): the fit keeps the slope b and RSS = 10 c².
ORTHOGONAL_RESIDUAL = np.array([1.0, -2.0, 0.0, 2.0, -1.0])


def test_t_of_a_line_with_known_residuals_is_computed_by_hand():
    b, c = -0.01, 0.001
    values = 1.2 + b * np.arange(5) + c * ORTHOGONAL_RESIDUAL
    # s² = 10 c² / (n − 2) = 10 c² / 3, Σ(x − x̄)² = 10, SE = c / √3, t = b √3 / c.
    assert ols_slope(values) == pytest.approx(b)
    assert ols_t_statistic(values) == pytest.approx(b * np.sqrt(3) / c, rel=1e-9)
    assert ols_t_statistic(values) == pytest.approx(-17.3205081, rel=1e-7)


def test_t_matches_scipy_linregress_on_a_noisy_line():
    from scipy import stats

    rng = np.random.default_rng(5)
    x = np.arange(10)
    values = 1.2 - 3e-4 * x + rng.normal(0.0, 2e-3, 10)
    fit = stats.linregress(x, values)
    assert ols_t_statistic(values) == pytest.approx(fit.slope / fit.stderr, rel=1e-9)


def test_t_without_a_noise_estimate_is_defined():
    assert ols_t_statistic([]) == 0.0 and ols_t_statistic([1.0]) == 0.0
    assert ols_t_statistic([1.0, 2.0]) == 0.0, "n < 3: no residual degree of freedom, counts as flat"
    assert ols_t_statistic([1.5] * 8) == 0.0, "a constant sequence is flat"
    assert ols_t_statistic(1.0 - 1e-4 * np.arange(10)) == -np.inf, "exactly on a falling line"
    assert ols_t_statistic(1.0 + 1e-4 * np.arange(10)) == np.inf


def test_t_is_invariant_to_scale_and_offset():
    values = 1.2 - 3e-4 * np.arange(10) + np.random.default_rng(2).normal(0.0, 2e-3, 10)
    assert ols_t_statistic(10.0 * values + 5.0) == pytest.approx(ols_t_statistic(values), rel=1e-9)


def test_relative_slope_and_its_missing_reference():
    assert relative_slope(-3e-3, 1.5) == pytest.approx(-2e-3)
    for reference in (None, 0.0, -1.0, np.nan, np.inf):
        assert relative_slope(-3e-3, reference) == 0.0


def test_scaled_slope_dispatches_on_the_units():
    values = 1.2 - 3e-4 * np.arange(10) + np.random.default_rng(3).normal(0.0, 2e-3, 10)
    assert scaled_slope(values, "absolute") == ols_slope(values)
    assert scaled_slope(values, "slope_noise") == ols_t_statistic(values)
    assert scaled_slope(values, "initial_mse", 1.2) == ols_slope(values) / 1.2
    with pytest.raises(ValueError, match="unknown threshold units"):
        scaled_slope(values, "furlongs")


def test_thresholds_in_each_unit_and_a_flat_mse_gives_the_authors_sigma():
    assert sigma_window(ABSOLUTE) == (-0.001, 0.0001) and switch_threshold(ABSOLUTE) == 0.001
    assert sigma_window(SLOPE_NOISE) == (-2.0, 0.2) and switch_threshold(SLOPE_NOISE) == 2.0
    assert sigma_window(INITIAL_MSE) == (-6.8e-4, 6.8e-5) and switch_threshold(INITIAL_MSE) == 6.0e-4
    assert valence_scale(ABSOLUTE) == 0.001 and valence_scale(SLOPE_NOISE) == 2.0
    for config in (ABSOLUTE, SLOPE_NOISE, INITIAL_MSE):
        assert adaptive_sigma(0.0, config) == pytest.approx(0.13727273, abs=1e-7), config.threshold_units
    assert adaptive_sigma(-np.inf, SLOPE_NOISE) == pytest.approx(0.01)
    assert adaptive_sigma(np.inf, SLOPE_NOISE) == pytest.approx(0.15)


def test_the_default_units_are_the_slope_noise_and_the_authors_constants_one_flag_away():
    """The default is chosen by results/thresholds/ (σ follows the slope there); absolute keeps the authors' numbers."""
    assert MonitorConfig().threshold_units == "slope_noise"
    assert (ABSOLUTE.slope_at_sigma_min, ABSOLUTE.slope_at_sigma_max) == (-0.001, 0.0001)
    assert ABSOLUTE.switch_threshold == 0.001


@pytest.mark.parametrize("slope, sigma", [(-0.0005, 0.07363636), (0.0, 0.13727273), (5e-5, 0.14363636)])
def test_absolute_units_reproduce_the_authors_table_through_the_monitor(slope, sigma):
    """AC §6.5: a linear MSE buffer with slope s gives σ = 0.01 + 127.27·(s + 0.001)."""
    monitor = MseMonitor(ABSOLUTE)
    for k in range(10):
        monitor.update(1.2 + slope * k, 10)
    assert monitor.slope == pytest.approx(slope, abs=1e-12)
    assert monitor.scaled_slope == monitor.slope, "absolute: the scaled slope is the raw one, bit for bit"
    assert monitor.sigma == pytest.approx(sigma, abs=1e-7)


def _sigmas(config, sequence):
    monitor = MseMonitor(config)
    sigmas = []
    for mse in sequence:
        monitor.update(mse, 10)
        sigmas.append(monitor.sigma)
    return np.array(sigmas)


def test_scale_free_sigma_ignores_the_mse_scale_absolute_does_not():
    rng = np.random.default_rng(7)
    sequence = 1.2 - 2e-4 * np.arange(30) + rng.normal(0.0, 3e-4, 30)
    for config in (SLOPE_NOISE, INITIAL_MSE):
        assert _sigmas(config, 10.0 * sequence) == pytest.approx(_sigmas(config, sequence), rel=1e-9, abs=1e-12), \
            config.threshold_units
    absolute, scaled = _sigmas(ABSOLUTE, sequence), _sigmas(ABSOLUTE, 10.0 * sequence)
    assert np.max(np.abs(absolute - scaled)) > 0.05, "absolute thresholds are on one MSE scale"


def test_slope_noise_sigma_follows_the_trend_through_noise():
    """The issue's regime: slope noise ≫ the absolute window, so absolute σ is an on/off switch."""
    rng = np.random.default_rng(11)
    noise = rng.normal(0.0, 6e-3, 10)
    falling = 1.2 - 2.5e-3 * np.arange(10) + noise
    assert ols_t_statistic(falling) < -2.0, "a steady fall of 2.5e-3 per entry under 6e-3 noise is significant"
    assert _sigmas(SLOPE_NOISE, falling)[-1] == pytest.approx(0.01)
    flat = 1.2 + noise
    t_flat = ols_t_statistic(flat)
    assert -2.0 < t_flat < 0.2
    assert _sigmas(SLOPE_NOISE, flat)[-1] == pytest.approx(0.01 + (t_flat + 2.0) / 2.2 * 0.14)


def test_on_a_flat_noisy_mse_only_absolute_sigma_depends_on_the_noise_level():
    """Share of flat MSE buffers whose σ lies strictly inside (σ_min, σ_max): in t units the same at
    any noise level (P(−2 < t₈ < 0.2) ≈ 0.54); in absolute units it collapses once the slope noise
    (here 2.8e-3 per entry, the issue's) is wider than the window of 1.1e-3."""
    rng = np.random.default_rng(12)
    shares = {}
    for sd in (5e-4, 2.5e-2):                          # slope noise: sd / √82.5 = 5.5e-5 and 2.8e-3
        for config in (ABSOLUTE, SLOPE_NOISE):
            sigmas = np.array([_sigmas(config, 1.2 + rng.normal(0.0, sd, 10))[-1] for _ in range(400)])
            shares[config.threshold_units, sd] = np.mean((sigmas > 0.01 + 1e-9) & (sigmas < 0.15 - 1e-9))
    assert shares["slope_noise", 5e-4] == pytest.approx(0.54, abs=0.07)
    assert shares["slope_noise", 2.5e-2] == pytest.approx(0.54, abs=0.07)
    assert shares["absolute", 5e-4] > 0.9
    assert shares["absolute", 2.5e-2] < 0.25, "the issue: σ flips between its ends"


def test_initial_mse_reference_is_the_first_entry_even_after_it_leaves_the_buffer():
    monitor = MseMonitor(INITIAL_MSE)
    for k in range(15):
        monitor.update(2.0 - 0.01 * k, 10)
    assert monitor.reference == 2.0 and 2.0 not in monitor.buffer
    assert monitor.scaled_slope == pytest.approx(-0.01 / 2.0)


def test_buffer_size_follows_the_raw_sign_in_every_unit():
    for config in (ABSOLUTE, SLOPE_NOISE, INITIAL_MSE):
        monitor = MseMonitor(config)
        size = 20
        for mse in [1.0, 1.001, 1.0005]:
            size = monitor.update(mse, size)
        assert size == 22, config.threshold_units


def _kept(config, errors):
    """Does the selector keep goal 0 without counting dwell, given goal 0's error sequence?"""
    buffers = GoalErrorBuffers(9, dataclasses.replace(config, pe_buffer_initial=50, pe_buffer_max=50))
    for error in errors:
        buffers.append(0, error)
    selector = GoalSelector(9, config, ScriptedRng(integers=[0]))
    selector.select(np.zeros(9))
    selector.select(buffers.scaled_slopes())
    return selector.dwell == 0


def test_switch_rule_in_slope_noise_units_keeps_a_clean_slow_descent_not_a_noisy_steep_one():
    rng = np.random.default_rng(4)
    x = np.arange(30)
    clean_slow = 1.0 - 1e-4 * x + rng.normal(0.0, 1e-5, 30)       # slope 1e-4 < threshold 1e-3, t ≪ −2
    noisy_steep = 1.0 - 2e-3 * x + rng.normal(0.0, 0.2, 30)       # slope < −1e-3 in absolute, |t| < 2
    assert ols_slope(noisy_steep) < -1e-3 and ols_t_statistic(noisy_steep) > -2.0
    assert ols_t_statistic(clean_slow) < -2.0
    assert not _kept(ABSOLUTE, clean_slow) and _kept(SLOPE_NOISE, clean_slow)
    assert _kept(ABSOLUTE, noisy_steep) and not _kept(SLOPE_NOISE, noisy_steep)


def test_switch_rule_in_scale_free_units_ignores_the_error_scale():
    errors = 1.0 - 2e-3 * np.arange(20) + np.random.default_rng(6).normal(0.0, 4e-3, 20)
    for factor in (0.1, 1.0, 10.0):
        assert _kept(SLOPE_NOISE, factor * errors), factor
        assert _kept(INITIAL_MSE, factor * errors), factor
    assert _kept(ABSOLUTE, errors) and not _kept(ABSOLUTE, 0.1 * errors)


def test_goal_reference_is_the_runs_first_goal_error():
    buffers = GoalErrorBuffers(9, INITIAL_MSE)
    buffers.append(3, 2.0)
    for k in range(6):
        buffers.append(5, 1.0 - 0.01 * k)
    assert buffers.reference == 2.0
    assert buffers.scaled_slopes()[5] == pytest.approx(-0.01 / 2.0)
    assert buffers.scaled_slopes()[3] == 0.0, "too few errors for a slope"


def test_absolute_scaled_goal_slopes_are_the_raw_ones():
    buffers = GoalErrorBuffers(9, ABSOLUTE)
    rng = np.random.default_rng(8)
    for goal in rng.integers(9, size=200):
        buffers.append(int(goal), float(rng.random()))
    assert np.array_equal(buffers.scaled_slopes(), buffers.slopes())


def test_valence_reads_the_active_units():
    assert valence(-2.0, valence_scale(SLOPE_NOISE)) == pytest.approx(np.tanh(1.0))
    assert valence(-np.inf, valence_scale(SLOPE_NOISE)) == 1.0


@pytest.mark.parametrize("config", [ABSOLUTE, SLOPE_NOISE, INITIAL_MSE], ids=lambda c: c.threshold_units)
def test_monitor_state_round_trip_continues_bit_exactly(config):
    rng = np.random.default_rng(9)
    mse = 1.2 - 1e-3 * np.arange(60) + rng.normal(0.0, 3e-3, 60)
    errors = rng.random(400)
    goals = rng.integers(9, size=400)
    a, buffers_a = MseMonitor(config), GoalErrorBuffers(9, config)
    for k in range(25):
        buffers_a.resize(a.update(mse[k], buffers_a.max_size))
    for k in range(150):
        buffers_a.append(int(goals[k]), errors[k])
    b, buffers_b = MseMonitor(config), GoalErrorBuffers(9, config)
    b.restore(a.state())
    buffers_b.restore(buffers_a.state())
    assert b.reference == a.reference and buffers_b.reference == buffers_a.reference
    for k in range(25, 60):
        assert b.update(mse[k], 10) == a.update(mse[k], 10)
        assert (b.sigma, b.slope, b.scaled_slope) == (a.sigma, a.slope, a.scaled_slope)
    for k in range(150, 400):
        buffers_a.append(int(goals[k]), errors[k])
        buffers_b.append(int(goals[k]), errors[k])
        assert np.array_equal(buffers_a.scaled_slopes(), buffers_b.scaled_slopes())


def test_a_state_from_before_threshold_units_restores_in_absolute_units_only():
    monitor = MseMonitor(ABSOLUTE)
    for mse in [1.3, 1.25, 1.24]:
        monitor.update(mse, 10)
    old = {key: value for key, value in monitor.state().items() if key not in ("scaled_slope", "reference")}
    buffers = GoalErrorBuffers(9, ABSOLUTE)
    for error in [1.0, 0.9, 0.85, 0.8, 0.7]:
        buffers.append(1, error)
    old_buffers = {"buffers": buffers.state()["buffers"], "max_size": buffers.max_size}
    restored, restored_buffers = MseMonitor(ABSOLUTE), GoalErrorBuffers(9, ABSOLUTE)
    restored.restore(old)
    restored_buffers.restore(old_buffers)
    assert restored.scaled_slope == monitor.slope and restored.sigma == monitor.sigma
    assert np.array_equal(restored_buffers.scaled_slopes(), buffers.slopes())
    with pytest.raises(PemjError, match="predates monitor.threshold_units"):
        MseMonitor(SLOPE_NOISE).restore(old)
    with pytest.raises(PemjError, match="predates monitor.threshold_units"):
        GoalErrorBuffers(9, INITIAL_MSE).restore(old_buffers)
    GoalErrorBuffers(9, SLOPE_NOISE).restore(old_buffers)   # t needs no reference
