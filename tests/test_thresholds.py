"""The thresholds figure, goal-visit statistics, and metrics.csv from before threshold units."""

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest

from pemj.common.config import Config, MonitorConfig, config_to_dict
from pemj.presentation.plots import goal_visits, monitor_config_of, plot_run, plot_thresholds
from pemj.experiment.runlog import LEGACY_METRIC_COLUMNS, METRIC_COLUMNS, METRICS_FILE, RunLog, metric_columns

COMMITTED_RUN = Path(__file__).resolve().parents[1] / "results" / "grid-v1" / "exp0" / "seed0"


def test_goal_visits_classify_how_visits_end():
    min_dwell = 3                                  # a visit the slope rule never holds lasts 4 iterations
    goal = np.array([0] * 4 + [1] * 6 + [2] * 2 + [3] * 4 + [4] * 7)
    slope = np.zeros(goal.size)
    slope[[4, 5]] = -1.0                           # goal 1 read as improving twice
    visits = goal_visits(goal, slope, 0.5, min_dwell)
    assert visits["visits"] == 4, "the last, open visit is left out"
    assert visits["at_min_dwell"] == 0.5 and visits["extended"] == 0.25 and visits["cut_short"] == 0.25
    stays = goal.size - 5
    assert visits["held_by_slope"] == pytest.approx(2 / stays)


def test_goal_visits_without_complete_visits_are_nan():
    visits = goal_visits(np.zeros(10, dtype=int), np.zeros(10), 0.1, 3)
    assert visits["visits"] == 0 and np.isnan(visits["at_min_dwell"])


def _fake_metrics(n, rng, units):
    metrics = {column: np.zeros(n) for column in METRIC_COLUMNS}
    metrics["iteration"] = np.arange(n, dtype=float)
    metrics["mse_updated"] = (np.arange(n) % 40 == 0).astype(float)
    scale = {"absolute": 3e-3, "slope_noise": 2.0, "initial_mse": 2e-3}[units]
    metrics["mse_slope_scaled"] = rng.normal(0.0, scale, n)
    metrics["goal"] = np.repeat(rng.integers(9, size=n // 51 + 1), 51)[:n].astype(float)
    metrics["goal_slope_scaled"] = rng.normal(0.0, scale, n)
    metrics["random_command"] = (rng.random(n) < 0.03).astype(float)
    metrics["sigma"] = rng.uniform(0.01, 0.15, n)
    for g in range(9):
        metrics[f"buffer_goal_{g}"] = np.full(n, 10.0)
    return metrics


@pytest.mark.parametrize("units", ["absolute", "slope_noise", "initial_mse"])
def test_plot_thresholds_writes_a_figure_in_each_unit(tmp_path, units):
    rng = np.random.default_rng(0)
    metrics = _fake_metrics(2000, rng, units)
    if units == "slope_noise":
        metrics["mse_slope_scaled"][[40, 80]] = [-np.inf, np.inf]
    monitor = dataclasses.replace(MonitorConfig(), threshold_units=units)
    path = plot_thresholds(metrics, monitor, tmp_path / f"{units}.png", "test")
    assert path.stat().st_size > 10_000


def test_plot_thresholds_survives_a_run_too_short_for_slopes(tmp_path):
    metrics = _fake_metrics(3, np.random.default_rng(1), "absolute")
    assert plot_thresholds(metrics, MonitorConfig(), tmp_path / "short.png", "test").is_file()


def _legacy_run(folder):
    config = config_to_dict(Config())
    del config["monitor"]["threshold_units"]
    log = RunLog(folder)
    log.create(config, {"seed": 0})
    rows = [",".join(LEGACY_METRIC_COLUMNS)]
    for t in range(3):
        row = {column: "0" for column in LEGACY_METRIC_COLUMNS}
        row.update(iteration=str(t), mse_slope=repr(-0.5 * t), goal=str(t), **{f"slope_goal_{t}": repr(0.25 + t)})
        rows.append(",".join(row[column] for column in LEGACY_METRIC_COLUMNS))
    (folder / METRICS_FILE).write_text("\n".join(rows) + "\n")
    return log


def test_old_metrics_read_with_scaled_slopes_equal_to_the_raw_ones(tmp_path):
    log = _legacy_run(tmp_path / "old")
    metrics = log.read_metrics()
    assert set(metrics) == set(metric_columns(views=False))   # the view columns came later, with the bodies
    np.testing.assert_array_equal(metrics["mse_slope_scaled"], [0.0, -0.5, -1.0])
    np.testing.assert_array_equal(metrics["goal_slope_scaled"], [0.25, 1.25, 2.25])
    assert monitor_config_of(log.read_config()).threshold_units == "absolute"


def test_an_old_metrics_file_resumes_with_its_own_columns(tmp_path):
    log = _legacy_run(tmp_path / "old")
    log.open_metrics(keep_rows=2)
    log.append_metrics({"iteration": 2, "mse_slope": 0.125, "goal": 1, "slope_goal_1": -0.5,
                        "mse_slope_scaled": 99.0})
    log.close()
    header = (tmp_path / "old" / METRICS_FILE).read_text().splitlines()[0]
    assert header.split(",") == list(LEGACY_METRIC_COLUMNS)
    metrics = log.read_metrics()
    assert metrics["mse_slope_scaled"][2] == 0.125 and metrics["goal_slope_scaled"][2] == -0.5


@pytest.mark.skipif(not (COMMITTED_RUN / "metrics.csv").is_file(), reason="no committed grid run")
def test_plot_run_draws_thresholds_for_a_committed_run(tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(COMMITTED_RUN, folder, ignore=shutil.ignore_patterns("figures"))
    written = plot_run(folder)
    assert folder / "figures" / "thresholds.png" in written
    assert (folder / "figures" / "thresholds.png").stat().st_size > 10_000
