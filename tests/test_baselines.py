"""The field's standard baselines (pemj.motivation.selection; docs/baselines.md): each rule's behaviour, and each
baseline
config run end to end on the tiny world, deterministic from its seed and resumed bit for bit."""

from pathlib import Path

import numpy as np
import pytest

from pemj.common.config import GOAL_RULES, MonitorConfig, SelectionConfig, build_config
from pemj.common.errors import PemjError
from pemj.experiment.runlog import RunLog
from pemj.motivation.selection import (LearningProgressSelector, PredictionErrorSelector, RandomGoalSelector,
                            goal_selector_factory)

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "tiny.yaml")
BASELINES = ("random_motor", "random_goal", "learning_progress", "prediction_error")
"""The baseline configs in configs/ (issue 26)."""


def _rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def _goals_over(selector, iterations: int, errors=None) -> list[int]:
    slopes = np.zeros(selector.n_goals)
    if errors is None:
        return [selector.select(slopes) for _ in range(iterations)]
    return [selector.select(slopes, current_errors=errors) for _ in range(iterations)]


def test_every_goal_rule_of_the_config_has_a_factory():
    for rule in GOAL_RULES:
        config = build_config([], [f"selection.goal_rule={rule}"])
        selector = goal_selector_factory(config)(9, config.monitor, _rng())
        extra = {"current_errors": np.ones(9)} if getattr(selector, "wants_current_errors", False) else {}
        assert 0 <= selector.select(np.zeros(9), **extra) < 9


def test_random_goal_babbling_holds_each_goal_for_the_papers_dwell_and_draws_every_goal():
    monitor = MonitorConfig(min_dwell=4)
    goals = _goals_over(RandomGoalSelector(9, monitor, _rng()), 5 * 400)
    blocks = np.array(goals).reshape(-1, 5)
    assert np.all(blocks == blocks[:, :1]), "a goal is held for min_dwell + 1 iterations"
    counts = np.bincount(blocks[:, 0], minlength=9)
    assert counts.min() > 0 and counts.sum() == 400
    expected = 400 / 9
    assert np.sum((counts - expected) ** 2 / expected) < 27.9, "chi-square, 8 dof, p = 0.0005"


def test_curiosity_picks_the_goal_with_the_largest_current_error_at_each_switch():
    selector = PredictionErrorSelector(9, MonitorConfig(min_dwell=2), _rng())
    errors = np.array([0.1, 0.5, 0.3, 0.9, 0.2, 0.0, 0.4, 0.8, 0.7])
    assert _goals_over(selector, 3, errors) == [3, 3, 3]
    errors[3] = 0.0
    assert _goals_over(selector, 3, errors) == [7, 7, 7]
    with pytest.raises(PemjError, match="current error"):
        PredictionErrorSelector(9, MonitorConfig(), _rng()).select(np.zeros(9))


def test_learning_progress_is_the_absolute_sample_covariance_of_time_and_competence():
    selector = LearningProgressSelector(3, MonitorConfig(), _rng(), SelectionConfig(progress_window=4))
    for error in (2.0, 1.5, 1.0, 0.5):  # the first error (2.0) is the unit: competences -1, -0.75, -0.5, -0.25
        selector.observe(1, error)
    selector.observe(2, None)  # a random command's None changes nothing
    competences = np.array([-1.0, -0.75, -0.5, -0.25])
    expected = abs(np.cov(np.arange(4.0), competences)[0, 1])
    assert selector.progress() == pytest.approx([0.0, expected, 0.0], abs=1e-15)
    assert selector.windows[1][-1] == -0.25 and list(selector.windows[2]) == [-1.0] * 4


def test_learning_progress_prefers_the_goal_that_progresses_and_keeps_epsilon_random_goals():
    selection = SelectionConfig(progress_window=15, progress_temperature=6.0, progress_epsilon=0.1)
    selector = LearningProgressSelector(9, MonitorConfig(min_dwell=0), _rng(3), selection)
    selector.observe(0, 1.0)
    for error in np.linspace(1.0, 0.0, 15):  # goal 4's error falls from the first error to 0
        selector.observe(4, float(error))
    picks = np.bincount(_goals_over(selector, 4000), minlength=9) / 4000
    progress = selector.progress()
    weights = np.exp(6.0 * (progress - progress.max()))
    expected = 0.9 * weights / weights.sum() + 0.1 / 9
    assert picks == pytest.approx(expected, abs=0.025), "4000 draws: 0.025 is over 4 standard errors"
    assert np.argmax(picks) == 4


@pytest.mark.parametrize("factory", [RandomGoalSelector, PredictionErrorSelector,
                                     lambda n, m, r: LearningProgressSelector(n, m, r, SelectionConfig())])
def test_each_rule_restores_its_state_and_goes_on_as_if_never_stopped(factory):
    errors = np.linspace(0.1, 0.9, 9)
    whole = factory(9, MonitorConfig(min_dwell=3), _rng(5))
    cut = factory(9, MonitorConfig(min_dwell=3), _rng(5))
    for selector in (whole, cut):
        for step in range(10):
            selector.select(np.zeros(9), current_errors=errors)
            if hasattr(selector, "observe"):
                selector.observe(step % 9, 1.0 / (step + 1))
    state = cut.state()
    resumed = factory(9, MonitorConfig(min_dwell=3), _rng(99))
    resumed.restore(state)
    assert _goals_over(resumed, 40, errors) == _goals_over(whole, 40, errors)


def test_a_python_goal_selector_and_a_config_goal_rule_are_not_both_taken(tiny_cache, tmp_path):
    from pemj.experiment.loop import start_run
    from pemj.motivation.monitor import GoalSelector

    config = build_config([TINY, str(ROOT / "configs" / "random_goal.yaml")], ["run.iterations=2"])
    with pytest.raises(PemjError, match="replaces selection.goal_rule"):
        start_run(config, tmp_path / "run", goal_selector=GoalSelector)


def _run(folder: Path, baseline: str, stop_at: int | None = None) -> None:
    from pemj.experiment.loop import resume_run, start_run

    sets = ["run.iterations=63", "run.checkpoint_every=10", "monitor.min_dwell=6", "run.video_frames=0"]
    config = build_config([TINY, str(ROOT / "configs" / f"{baseline}.yaml")], sets)

    def stop(iteration: int, row: dict) -> None:
        if iteration == stop_at:
            raise KeyboardInterrupt

    if stop_at is None:
        start_run(config, folder)
        return
    with pytest.raises(KeyboardInterrupt):
        start_run(config, folder, stop)
    resume_run(folder)


@pytest.mark.gl
@pytest.mark.parametrize("baseline", BASELINES)
def test_each_baseline_runs_is_deterministic_and_resumes_bit_for_bit(baseline, tiny_cache, tmp_path):
    _run(tmp_path / "a", baseline)
    _run(tmp_path / "b", baseline)
    _run(tmp_path / "cut", baseline, stop_at=27)
    metrics = (tmp_path / "a" / "metrics.csv").read_bytes()
    assert metrics == (tmp_path / "b" / "metrics.csv").read_bytes(), "the same seed gives the same bytes"
    assert metrics == (tmp_path / "cut" / "metrics.csv").read_bytes(), "a resumed run equals an uninterrupted one"
    rows = RunLog(tmp_path / "a").read_metrics()
    assert rows["iteration"].size == 63
    if baseline == "random_motor":
        assert np.all(rows["random_command"] == 1) and np.all(np.isnan(rows["goal"]))
        assert np.all(np.isnan(rows["goal_error"])) and np.all(np.isnan(rows["intended_x"]))
    else:
        goals = rows["goal"].reshape(-1, 7)[:, 0]  # held min_dwell + 1 = 7 iterations
        assert np.all(rows["goal"].reshape(-1, 7) == goals[:, None])
        assert np.isfinite(rows["goal_error"][rows["random_command"] == 0]).all()


@pytest.mark.gl
def test_pemj_run_of_random_motor_babbling_says_it_pursues_no_goal_and_draws_no_goal_figures(tiny_cache, tmp_path,
                                                                                            capsys):
    from pemj.cli import main

    folder = tmp_path / "babbling"
    assert main(["run", "--config", TINY, "--config", str(ROOT / "configs" / "random_motor.yaml"),
                 "--iterations", "4", "--out", str(folder)]) == 0
    err = capsys.readouterr().err
    assert "goal None" not in err and "Traceback" not in err
    figures = {path.name for path in (folder / "figures").iterdir()}
    assert {"mse.png", "exploration.png", "valence.png"} <= figures
    assert not {"goals.png", "thresholds.png"} & figures


def test_random_motor_babbling_with_the_authors_crash_on_a_first_random_command_is_refused():
    with pytest.raises(PemjError, match="would stop every run at iteration 0"):
        build_config([str(ROOT / "configs" / "random_motor.yaml")], ["monitor.authors_crash_on_first_random=true"])
