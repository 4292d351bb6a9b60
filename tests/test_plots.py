"""One run's figures say what they show: captions on camera.gif, thresholds in view, labels apart."""

import dataclasses
import itertools

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.text import Text
from PIL import Image

from pemj.presentation import plots
from pemj.common.config import Config, MonitorConfig, config_to_dict
from pemj.motivation.monitor import GoalErrorBuffers, sigma_window, switch_threshold
from pemj.presentation.plots import (
    GIF_CAPTION_PX,
    GIF_FRAME_SECONDS,
    GIF_SCALE,
    LABEL_GAP,
    MARKER_CLEARANCE,
    gif_captions,
    goal_scaled_slopes,
    plot_dynamics,
    plot_exploration,
    plot_goals,
    plot_run,
    spread_labels,
    write_gif,
)
from pemj.experiment.runlog import GOALS_FILE, METRIC_COLUMNS, VIDEO_FILE, RunLog

N_GOALS = 9


@pytest.fixture
def figures(monkeypatch):
    """The figures that plots' functions make, kept (and still saved) so a test can read their axes."""
    kept = []
    save = plots._save

    def keep(figure, path):
        kept.append(figure)
        return save(figure, path)

    monkeypatch.setattr(plots, "_save", keep)
    return kept


def _axis_labelled(figure, text):
    return next(axis for axis in figure.axes if text in axis.get_ylabel())


def _horizontal_lines_at(axis, level):
    return [line for line in axis.get_lines()
            if len(line.get_ydata()) and np.allclose(np.asarray(line.get_ydata(), dtype=float), level)]


def _simulated_run(units, n=600, seed=0):
    """Metrics rows of a run's goal level, driven through the real GoalErrorBuffers (goal switches,
    random commands, B resized every 40 iterations), and every goal's scaled slope after each iteration."""
    monitor = dataclasses.replace(MonitorConfig(), threshold_units=units)
    buffers = GoalErrorBuffers(N_GOALS, monitor)
    rng = np.random.default_rng(seed)
    metrics = {column: np.zeros(n) for column in METRIC_COLUMNS}
    expected = np.zeros((n, N_GOALS))
    goal = 0
    for t in range(n):
        if t % 40 == 0:
            buffers.resize(int(rng.integers(monitor.pe_buffer_min, monitor.pe_buffer_max + 1)))
        if rng.random() < 0.08:
            goal = int(rng.integers(N_GOALS))
        random_command = rng.random() < 0.05
        error = np.nan
        if not random_command:
            error = float(rng.gamma(2.0, 0.2) + 2.0 / (1.0 + t / 60.0))
            buffers.append(goal, error)
        expected[t] = buffers.scaled_slopes()
        raw, lengths = buffers.slopes(), buffers.lengths()
        metrics["iteration"][t], metrics["goal"][t], metrics["goal_error"][t] = t, goal, error
        metrics["random_command"][t] = float(random_command)
        metrics["goal_slope_scaled"][t] = expected[t, goal]
        for g in range(N_GOALS):
            metrics[f"slope_goal_{g}"][t], metrics[f"buffer_goal_{g}"][t] = raw[g], lengths[g]
    metrics["position_x"], metrics["position_y"] = rng.uniform(0.0, 1.0, (2, n))
    metrics["sigma"] = np.full(n, 0.05)
    metrics["amplitude_mm"] = rng.uniform(0.0, 300.0, n)
    metrics["buffer_size"] = np.full(n, 10.0)
    metrics["mse_updated"] = (np.arange(n) % 40 == 0).astype(float)
    metrics["forward_mse"] = 2.0 / (1.0 + np.arange(n) / 100.0)
    metrics["inverse_mse"] = metrics["forward_mse"] / 10.0
    return metrics, monitor, expected


@pytest.mark.parametrize("units", ["absolute", "slope_noise", "initial_mse"])
def test_goal_slopes_are_rebuilt_exactly_for_every_goal(units):
    metrics, monitor, expected = _simulated_run(units)
    slopes = goal_scaled_slopes(metrics, monitor)
    np.testing.assert_array_equal(slopes, expected)
    assert np.count_nonzero(slopes) > slopes.size // 3, "the simulation gives most goals a slope"


def _with_mse_slopes(metrics, typical, spike, rng):
    """Scaled MSE slopes held between updates every 40 iterations: the first real update a spike."""
    updates = np.flatnonzero(metrics["mse_updated"] == 1)
    values = rng.normal(0.0, typical, updates.size)
    values[0], values[1] = 0.0, spike
    metrics["mse_slope_scaled"] = values[np.searchsorted(updates, np.arange(metrics["iteration"].size),
                                                         side="right") - 1]
    metrics["mse_slope"] = metrics["mse_slope_scaled"]
    return metrics


@pytest.mark.parametrize("units, typical, spike", [("absolute", 0.01, -0.13), ("slope_noise", 3.0, -400.0)])
def test_dynamics_slope_axis_shows_the_sigma_window_and_the_sign_line(tmp_path, figures, units, typical, spike):
    metrics, monitor, _ = _simulated_run(units, n=2000)
    metrics = _with_mse_slopes(metrics, typical, spike, np.random.default_rng(2))
    plot_dynamics(metrics, tmp_path / "dynamics.png", "test", monitor, motor_range_mm=750.0)
    axis = _axis_labelled(figures[-1], "MSE-buffer slope")
    bottom, top = axis.get_ylim()
    low, high = sigma_window(monitor)
    assert bottom < low < high < top and bottom < 0.0 < top
    assert bottom > spike / 2, "the first spike does not set the axis"
    assert _horizontal_lines_at(axis, low) and _horizontal_lines_at(axis, high) and _horizontal_lines_at(axis, 0.0)
    notes = " ".join(text.get_text() for text in axis.texts)
    assert "1 of 49 MSE updates off the axis" in notes and f"{spike:.3g}" in notes
    sigma_axis = _axis_labelled(figures[-1], "exploration σ")
    assert "× 750 mm" in sigma_axis.get_ylabel()


def test_goals_share_one_slope_scale_with_the_switch_threshold(tmp_path, figures):
    metrics, monitor, _ = _simulated_run("slope_noise", n=1500)
    plot_goals(metrics, tmp_path / "goals.png", "test", monitor, N_GOALS)
    panels = [axis for axis in figures[-1].axes if axis.get_title().startswith("goal ")]
    assert len(panels) == N_GOALS
    limits = {axis.get_ylim() for axis in panels}
    assert len(limits) == 1, "one y-scale across the goals"
    (bottom, top), = limits
    threshold = switch_threshold(monitor)
    assert bottom < -threshold < 0.0 < top
    assert all(_horizontal_lines_at(axis, -threshold) for axis in panels)
    assert all(axis.get_yscale() == "symlog" for axis in panels)
    slopes = plots.goal_scaled_slopes(metrics, monitor)
    finite = slopes[np.isfinite(slopes)]
    assert bottom <= finite.min() and finite.max() <= top, "no slope is cut off"
    selected_axis = figures[-1].axes[0]
    assert [int(tick) for tick in selected_axis.get_yticks()] == list(range(N_GOALS)), "every goal ticked"
    legend = figures[-1].axes[1].get_legend()
    assert "switch threshold" in " ".join(text.get_text() for text in legend.get_texts())


def test_spread_labels_keeps_labels_apart_and_off_the_markers():
    rng = np.random.default_rng(3)
    for points in (np.full((9, 2), 0.5), rng.normal(0.55, 0.02, (9, 2)), rng.random((16, 2)),
                   np.array([[0.0, 0.0]] * 4 + [[1.0, 1.0]] * 5)):
        labels = spread_labels(points)
        np.testing.assert_array_equal(labels, spread_labels(points))
        for i, j in itertools.combinations(range(len(points)), 2):
            assert np.linalg.norm(labels[i] - labels[j]) >= 0.99 * LABEL_GAP
        assert np.linalg.norm(labels[:, None] - points[None], axis=-1).min() >= 0.99 * MARKER_CLEARANCE
        assert np.abs(labels - points).max() < 4 * LABEL_GAP, "labels stay near their goals"


def test_exploration_labels_do_not_overlap_and_goal_paths_are_in_the_legend(tmp_path, figures):
    metrics, _, _ = _simulated_run("absolute", n=300)
    rng = np.random.default_rng(4)
    commands = np.clip(rng.normal(0.55, 0.03, (5, N_GOALS, 2)), 0.0, 1.0)   # a cluster like exp4's goals
    goals = {"iterations": np.arange(0, 500, 100), "commands": commands}
    plot_exploration(metrics, goals, tmp_path / "exploration.png", "test", motor_range_mm=750.0)
    figure = figures[-1]
    axis = figure.axes[0]
    figure.set_dpi(plots.FIGURE_DPI)
    canvas = FigureCanvasAgg(figure)   # the figure was saved and closed: draw it again, as saved
    canvas.draw()
    renderer = canvas.get_renderer()
    boxes = [Text.get_window_extent(text, renderer)   # the label's text alone, not its leader line
             for text in axis.texts if text.get_text().isdigit()]
    assert len(boxes) == N_GOALS
    for a, b in itertools.combinations(boxes, 2):
        assert not a.overlaps(b), "goal labels overlap"
    legend = " ".join(text.get_text() for text in figure.legends[0].get_texts())
    assert "goal paths" in legend and "5 checkpoints" in legend and "where the camera looked" in legend
    assert "750 mm" in axis.get_xlabel()


def _gif_frames(path):
    with Image.open(path) as gif:
        frames, durations = [], []
        for k in range(gif.n_frames):
            gif.seek(k)
            frames.append(np.array(gif.convert("L")))
            durations.append(gif.info["duration"])
    return np.stack(frames), durations


def test_gif_frames_carry_their_caption_under_the_camera_view(tmp_path):
    rng = np.random.default_rng(5)
    raw = rng.integers(0, 256, (3, 64, 64), dtype=np.uint8)
    video = {"frames": raw, "iterations": np.array([0, 10, 20])}
    path = write_gif(video, tmp_path / "camera.gif", ["iteration 0\nx 0 mm", "iteration 10\nx 5 mm",
                                                      "iteration 10\nx 5 mm"])
    frames, durations = _gif_frames(path)
    side = 64 * GIF_SCALE
    assert frames.shape == (3, side + GIF_CAPTION_PX, side)
    assert all(duration == GIF_FRAME_SECONDS * 1000 > 0 for duration in durations)
    enlarged = np.repeat(np.repeat(raw, GIF_SCALE, axis=1), GIF_SCALE, axis=2)
    np.testing.assert_array_equal(frames[:, :side], enlarged)
    strips = frames[:, side:]
    assert (strips > 128).mean(axis=(1, 2)).min() > 0.01, "white text on each strip"
    assert not np.array_equal(strips[0], strips[1]) and np.array_equal(strips[1], strips[2])


def test_gif_of_colour_frames_keeps_them_and_captions_the_iteration_by_default(tmp_path):
    raw = np.zeros((2, 64, 64, 3), dtype=np.uint8)
    raw[..., 0] = 200
    path = write_gif({"frames": raw, "iterations": np.array([0, 7])}, tmp_path / "camera.gif")
    with Image.open(path) as gif:
        first = np.array(gif.convert("RGB"))
    assert first.shape == (64 * GIF_SCALE + GIF_CAPTION_PX, 64 * GIF_SCALE, 3)
    assert (first[:64 * GIF_SCALE, :, 0] == 200).all() and (first[:64 * GIF_SCALE, :, 1] == 0).all()
    assert gif_captions({"iterations": np.array([0, 7])}) == ["iteration 0", "iteration 7"]


def test_gif_captions_give_the_gantry_position_in_mm():
    metrics = {"iteration": np.array([0.0, 10.0]), "position_x": np.array([0.0, 0.5]),
               "position_y": np.array([1.0, 0.1])}
    captions = gif_captions({"iterations": np.array([10, 0, 99])}, metrics, motor_range_mm=750.0)
    assert captions == ["iteration 10\nx  375 mm, y   75 mm", "iteration 0\nx    0 mm, y  750 mm", "iteration 99"]


def test_plot_run_writes_every_figure_of_a_run_folder(tmp_path):
    metrics, monitor, _ = _simulated_run("slope_noise", n=400)
    metrics = _with_mse_slopes(metrics, 3.0, -50.0, np.random.default_rng(6))
    config = config_to_dict(Config())
    config["run"]["iterations"] = 400
    config["sim"]["motor_range_mm"] = 600.0
    folder = tmp_path / "exp9" / "seed2"
    log = RunLog(folder)
    log.create(config, {"seed": 2})
    log.open_metrics(0)
    for t in range(400):
        log.append_metrics({column: metrics[column][t] for column in METRIC_COLUMNS})
    log.close()
    rng = np.random.default_rng(7)
    log.save_arrays(GOALS_FILE, {"iterations": np.array([0, 200, 400]), "goals": rng.random((3, N_GOALS, 32)),
                                 "commands": rng.random((3, N_GOALS, 2))})
    log.save_arrays(VIDEO_FILE, {"iterations": np.array([0, 100, 200, 300]),
                                 "frames": np.zeros((4, 64, 64), dtype=np.uint8)})
    written = plot_run(folder)
    assert {path.name for path in written} == {"mse.png", "dynamics.png", "goals.png", "valence.png",
                                               "thresholds.png", "exploration.png", "goal_spread.png", "camera.gif"}
    frames, durations = _gif_frames(folder / "figures" / "camera.gif")
    strips = frames[:, 64 * GIF_SCALE:]
    assert len({strip.tobytes() for strip in strips}) == 4, "each frame's caption differs (iteration, position)"
    assert set(durations) == {80}
