"""Goal SOM: seeded, bounded, moving vs fixed, the authors' quirk, state round trip."""

import math

import numpy as np
import pytest

from pemj.common.config import GoalsConfig
from pemj.learning.goals import GoalSOM


def _codes(n, seed=0):
    return np.random.default_rng(seed).random((n, 32))


def test_moving_goals_start_uniform_in_unit_cube_and_are_seeded():
    a, b, c = GoalSOM(GoalsConfig(), 32, 11), GoalSOM(GoalsConfig(), 32, 11), GoalSOM(GoalsConfig(), 32, 12)
    assert a.goals.shape == (9, 32)
    assert np.all((a.goals >= 0) & (a.goals < 1))
    assert np.array_equal(a.goals, b.goals) and not np.array_equal(a.goals, c.goals)


def test_large_seeds_are_accepted():
    GoalSOM(GoalsConfig(), 32, 2**63 - 1)


@pytest.mark.parametrize("pace, lr", [(False, 0.5 / 2000), (True, 0.5 / 2000 * 2 / 16)])
def test_online_update_moves_the_winner_toward_the_code_by_the_learning_rate(pace, lr):
    # one code: step t = 0, so the full rate (pace off) or 2/16 of it (paced), σ 0.5
    som = GoalSOM(GoalsConfig(pace_to_authors=pace), 32, 0)
    code = _codes(1, 5)
    g = int(som.winners(code)[0])
    before = som.goals
    som.update(code)
    after = som.goals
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


def _clustered_window(som, n=16, spread=1e-3, seed=7):
    """n codes close together, far (≈ 0.5 per dim) from the goals, all nearest the same goal."""
    rng = np.random.default_rng(seed)
    centre = np.clip(som.goals[4] + 0.5 * np.sign(0.5 - som.goals[4]), 0.0, 1.0)
    codes = centre + spread * rng.standard_normal((n, 32))
    winners = som.winners(codes)
    assert np.all(winners == winners[0])
    return codes, int(winners[0])


def _pulls(config, codes, seed=5):
    """Displacement of every goal after one update from ``codes``, projected on (centre − goal)."""
    som = GoalSOM(config, 32, seed)
    before = som.goals
    som.update(codes)
    towards = codes.mean(axis=0) - before
    return np.sum((som.goals - before) * towards, axis=1) / np.sum(towards * towards, axis=1)


def test_default_pull_per_iteration_equals_the_authors_two_sample_update():
    from pemj.learning.goals import AUTHORS_WINNER_PULL

    codes, g = _clustered_window(GoalSOM(GoalsConfig(), 32, 5))
    paced = _pulls(GoalsConfig(), codes)
    authors = _pulls(GoalsConfig(authors_two_sample_update=True), codes)
    full = _pulls(GoalsConfig(pace_to_authors=False), codes)
    lr = 0.5 / 2000
    # the winner: 8 pairs × 2/16 of the rate × (1 + 16/17) = the authors' (33/17)·lr
    assert paced[g] / authors[g] == pytest.approx(1.0, rel=0.05)
    assert authors[g] == pytest.approx(AUTHORS_WINNER_PULL * lr, rel=0.01)
    assert AUTHORS_WINNER_PULL == pytest.approx(33 / 17)
    # pemj's previous default: 16 codes at the full rate, 16 / (33/17) ≈ 8.24 × the authors' pull
    assert full[g] / authors[g] == pytest.approx(16 / (33 / 17), rel=0.05)
    # every other goal is pulled as by the authors' update too (σ narrows on the second step)
    np.testing.assert_allclose(paced / authors, 1.0, rtol=0.05)


def test_pace_flags_select_the_update():
    codes = _codes(16, 3)
    results = {}
    for name, config in {"paced": GoalsConfig(), "full": GoalsConfig(pace_to_authors=False),
                         "authors": GoalsConfig(authors_two_sample_update=True),
                         "authors_unpaced": GoalsConfig(authors_two_sample_update=True, pace_to_authors=False)}.items():
        som = GoalSOM(config, 32, 8)
        som.update(codes)
        results[name] = som.goals
    assert not np.array_equal(results["paced"], results["full"])
    assert not np.array_equal(results["paced"], results["authors"])
    # the authors' quirk takes precedence: pace_to_authors is ignored with it
    assert np.array_equal(results["authors"], results["authors_unpaced"])
    # the full-rate update is one MiniSom update per code at t = 0 and the full rate
    reference = GoalSOM(GoalsConfig(pace_to_authors=False), 32, 8)
    for x in codes:
        reference.som.update(x, reference.som.winner(x), 0, 1)
    assert np.array_equal(results["full"], reference.goals)
    # paced: code i at the authors' step t = i mod 2 of max_iteration 32 (its rate: the test above)
    reference = GoalSOM(GoalsConfig(), 32, 8)
    for i, x in enumerate(codes):
        reference.som.update(x, reference.som.winner(x), i % 2, 32)
    assert np.array_equal(results["paced"], reference.goals)


def test_paced_update_resumes_bit_for_bit():
    """Determinism is test_online_updates_are_reproducible_and_stay_in_the_data_hull (the default is paced)."""
    whole = GoalSOM(GoalsConfig(), 32, 6)
    for it in range(30):
        whole.update(_codes(16, it))
    first = GoalSOM(GoalsConfig(), 32, 6)
    for it in range(15):
        first.update(_codes(16, it))
    resumed = GoalSOM(GoalsConfig(), 32, 99)
    resumed.restore(first.state())
    for it in range(15, 30):
        resumed.update(_codes(16, it))
    assert np.array_equal(resumed.goals, whole.goals)


def test_old_run_configs_without_the_pace_key_keep_the_full_rate_update():
    from pemj.common.config import Config, config_from_dict, config_to_dict

    old = config_to_dict(Config())
    del old["goals"]["pace_to_authors"]
    assert config_from_dict(old).goals.pace_to_authors is False
    assert config_from_dict(config_to_dict(Config())).goals.pace_to_authors is True
