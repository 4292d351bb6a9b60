"""Goal SOM: seeded, bounded, moving vs fixed, the authors' quirk, state round trip."""

import math

import numpy as np
import pytest

from pemj.config import GoalsConfig
from pemj.goals import GoalSOM


def _codes(n, seed=0):
    return np.random.default_rng(seed).random((n, 32))


def test_moving_goals_start_uniform_in_unit_cube_and_are_seeded():
    a, b, c = GoalSOM(GoalsConfig(), 32, 11), GoalSOM(GoalsConfig(), 32, 11), GoalSOM(GoalsConfig(), 32, 12)
    assert a.goals.shape == (9, 32)
    assert np.all((a.goals >= 0) & (a.goals < 1))
    assert np.array_equal(a.goals, b.goals) and not np.array_equal(a.goals, c.goals)


def test_large_seeds_are_accepted():
    GoalSOM(GoalsConfig(), 32, 2**63 - 1)


def test_online_update_moves_the_winner_toward_the_code_by_the_learning_rate():
    som = GoalSOM(GoalsConfig(), 32, 0)
    code = _codes(1, 5)
    g = int(som.winners(code)[0])
    before = som.goals
    som.update(code)
    after = som.goals
    lr = 0.5 / 2000
    np.testing.assert_allclose(after[g] - before[g], lr * (code[0] - before[g]), rtol=1e-9)
    # authors' neighbourhood exp(-d^2 / (2 pi sigma^2)) at grid distance 1, sigma 0.5
    gx, gy = divmod(g, 3)
    neighbour = (gx + 1 if gx < 2 else gx - 1) * 3 + gy
    expected = lr * math.exp(-1 / (2 * math.pi * 0.25)) * (code[0] - before[neighbour])
    np.testing.assert_allclose(after[neighbour] - before[neighbour], expected, rtol=1e-9)


def test_online_updates_are_reproducible_and_stay_in_the_data_hull():
    runs = []
    for _ in range(2):
        som = GoalSOM(GoalsConfig(), 32, 3)
        for it in range(20):
            som.update(_codes(16, it))
        runs.append(som.goals)
    assert np.array_equal(runs[0], runs[1])
    assert np.all((runs[0] >= 0) & (runs[0] <= 1))


def test_authors_two_sample_update_uses_only_the_two_oldest_codes():
    codes = _codes(16)
    quirk = GoalSOM(GoalsConfig(authors_two_sample_update=True), 32, 1)
    twice = GoalSOM(GoalsConfig(authors_two_sample_update=True), 32, 1)
    quirk.update(codes)
    twice.update(np.vstack([codes[:2], _codes(14, 9)]))
    assert np.array_equal(quirk.goals, twice.goals)
    full = GoalSOM(GoalsConfig(), 32, 1)
    full.update(codes)
    assert not np.array_equal(full.goals, quirk.goals)


def test_fixed_goals_pretrain_from_data_and_never_move():
    data = 0.25 + 0.5 * _codes(300)  # codes in [0.25, 0.75]
    som = GoalSOM(GoalsConfig(fixed=True), 32, 2)
    som.pretrain(data)
    goals = som.goals
    assert np.all((goals >= 0.25) & (goals <= 0.75))  # convex combinations of data codes
    som.update(_codes(16))
    assert np.array_equal(goals, som.goals)
    again = GoalSOM(GoalsConfig(fixed=True), 32, 2)
    again.pretrain(data)
    assert np.array_equal(goals, again.goals)


def test_state_restore_round_trip():
    som = GoalSOM(GoalsConfig(), 32, 4)
    som.update(_codes(16))
    state = som.state()
    other = GoalSOM(GoalsConfig(), 32, 99)
    other.restore(state)
    assert np.array_equal(other.goals, som.goals)
    som.update(_codes(16, 1))
    other.update(_codes(16, 1))
    assert np.array_equal(other.goals, som.goals)
    with pytest.raises(ValueError, match="shape"):
        GoalSOM(GoalsConfig(grid=2), 32, 0).restore(state)


def test_goal_index_is_gx_times_grid_plus_gy():
    som = GoalSOM(GoalsConfig(), 32, 0)
    weights = som.som.get_weights()
    assert np.array_equal(som.goals[1 * 3 + 2], weights[1, 2])
