"""Figures of one run, made from what the run wrote to disk. The only importer of matplotlib.

``pemj plot RUN_DIR`` writes into ``RUN_DIR/figures/``:

* ``mse.png`` – forward and inverse test-set MSE per iteration (paper Figs. mse_fwd / mse_inv);
* ``dynamics.png`` – movement amplitude, σ, MSE slope and goal-buffer size B (paper Fig. slopes);
* ``goals.png`` – selected goal over time and each goal's error slope (paper Fig. goal_buffer);
* ``valence.png`` – the emotional read-out: system valence and the selected goal's valence;
* ``thresholds.png`` – MSE and goal slopes against the σ window and the switch threshold, σ
  against the MSE slope, in the run's ``monitor.threshold_units``, with how goal visits end;
* ``exploration.png`` – where the camera went, with the goals as I(goal) at each checkpoint;
* ``goal_spread.png`` – how far apart the goals are at each checkpoint: mean pairwise distance of the
  goal codes and of I(goal), in mm (from goals.npz; a collapse of the moving goals shows here);
* ``camera.gif`` – the camera view during the run (imageio).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pemj.runlog import GOALS_FILE, VIDEO_FILE, RunLog

FIGURE_DPI = 110
GIF_FRAME_SECONDS = 0.08
GIF_SCALE = 3
"""Each 64×64 frame is enlarged 3× (nearest) in the GIF so that it can be seen."""


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(figure, path: Path) -> Path:
    figure.tight_layout()
    figure.savefig(path, dpi=FIGURE_DPI)
    _pyplot().close(figure)
    return path


MSE_REFERENCES = {
    "forward_mse": (("forward_mean", "predict the mean code", "--"),
                    ("offline_forward", "offline F, uniform memory", "-.")),
    "inverse_mse": (("inverse_mean", "predict the mean position", "--"),
                    ("offline_inverse", "offline I, uniform memory", "-.")),
}
"""Reference levels of run.json's ``reference`` drawn on ``mse.png``: (key, label, line style)."""


def plot_mse(metrics: dict[str, np.ndarray], path: Path, title: str, reference: dict | None = None) -> Path:
    """Forward and inverse test-set MSE per iteration, with the run's reference levels (run.json) when it
    has them; the y-axis starts at 0 and leaves out the first iterations' spike."""
    plt = _pyplot()
    figure, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    t = metrics["iteration"]
    reference = reference or {}
    units = {"forward_mse": "summed over 32 code dims", "inverse_mse": "2-D, normalised motor units²"}
    for axis, key, label in ((axes[0], "forward_mse", "forward model"), (axes[1], "inverse_mse", "inverse model")):
        values = metrics[key]
        axis.plot(t, values, lw=0.8, label=label)
        levels = []
        for name, text, style in MSE_REFERENCES[key]:
            if isinstance(reference.get(name), (int, float)):
                axis.axhline(reference[name], color="0.3", ls=style, lw=1.0, label=f"{text}: {reference[name]:.3g}")
                levels.append(float(reference[name]))
        after_start = values[40:] if values.size > 80 else values
        finite = after_start[np.isfinite(after_start)]
        axis.set_ylim(0.0, 1.1 * max([float(finite.max()) if finite.size else 1.0] + levels))
        axis.set_ylabel(f"test-set MSE\n({units[key]})")
        axis.grid(alpha=0.3)
        if levels:
            axis.legend(fontsize=8, loc="upper right")
    axes[0].set_title(title)
    axes[1].set_xlabel("iteration")
    return _save(figure, path)


def plot_dynamics(metrics: dict[str, np.ndarray], path: Path, title: str) -> Path:
    plt = _pyplot()
    figure, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    t = metrics["iteration"]
    directed = metrics["random_command"] == 0
    axes[0].plot(t[directed], metrics["amplitude_mm"][directed], lw=0.5, label="goal-directed")
    axes[0].plot(t[~directed], metrics["amplitude_mm"][~directed], ".", ms=2, color="tab:orange",
                 label="random command")
    axes[0].set_ylabel("movement amplitude, mm")
    axes[0].legend(loc="upper right", fontsize=7)
    axes[1].plot(t, metrics["sigma"], lw=0.8)
    axes[1].set_ylabel("exploration σ")
    axes[2].plot(t, metrics["mse_slope"], lw=0.8)
    axes[2].axhline(0.0, color="k", lw=0.5)
    axes[2].set_ylabel("MSE slope")
    axes[3].plot(t, metrics["buffer_size"], lw=0.8)
    axes[3].set_ylabel("goal buffer size B")
    axes[3].set_xlabel("iteration")
    for axis in axes:
        axis.grid(alpha=0.3)
    axes[0].set_title(title)
    return _save(figure, path)


def plot_goals(metrics: dict[str, np.ndarray], path: Path, title: str, n_goals: int = 9) -> Path:
    plt = _pyplot()
    figure, axes = plt.subplots(n_goals + 1, 1, figsize=(8, 1.1 * (n_goals + 1) + 1), sharex=True)
    t = metrics["iteration"]
    axes[0].plot(t, metrics["goal"], ".", ms=1.5)
    axes[0].set_ylim(-0.5, n_goals - 0.5)
    axes[0].set_ylabel("goal")
    axes[0].set_title(title)
    for g in range(n_goals):
        axis = axes[g + 1]
        selected = metrics["goal"] == g
        axis.plot(t, metrics[f"slope_goal_{g}"], lw=0.6, color="0.5")
        axis.plot(t[selected], metrics[f"slope_goal_{g}"][selected], ".", ms=1.5, color="tab:blue")
        axis.axhline(0.0, color="k", lw=0.4)
        axis.set_ylabel(f"slope {g}", fontsize=7)
        axis.tick_params(labelsize=6)
    axes[-1].set_xlabel("iteration (blue: the goal is selected)")
    return _save(figure, path)


def plot_valence(metrics: dict[str, np.ndarray], path: Path, title: str) -> Path:
    plt = _pyplot()
    figure, axes = plt.subplots(2, 1, figsize=(8, 4.5), sharex=True)
    t = metrics["iteration"]
    for axis, key, label in ((axes[0], "valence_system", "system valence"),
                             (axes[1], "valence_goal", "selected goal's valence")):
        values = metrics[key]
        axis.fill_between(t, 0, values, where=values >= 0, color="tab:green", lw=0, alpha=0.6)
        axis.fill_between(t, 0, values, where=values < 0, color="tab:red", lw=0, alpha=0.6)
        axis.set_ylim(-1.05, 1.05)
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    axes[0].set_title(f"{title}: valence > 0 while the error falls")
    axes[1].set_xlabel("iteration")
    return _save(figure, path)


SLOPE_UNITS = {
    "absolute": ("MSE per buffer entry", "goal error per buffer entry"),
    "slope_noise": ("t = slope / its standard error", "t = slope / its standard error"),
    "initial_mse": ("fraction of the first MSE per entry", "fraction of the first goal error per entry"),
}
"""Axis labels of the MSE slope and the goal slope in each ``monitor.threshold_units``."""


def goal_visits(goal: np.ndarray, goal_slope: np.ndarray, threshold: float, min_dwell: int) -> dict[str, float]:
    """How goal visits end, from the metrics' ``goal`` and ``goal_slope_scaled`` columns.

    A visit is a run of iterations on one goal; the last, still open, is left out. A visit
    that the slope rule never held lasts exactly ``min_dwell + 1`` iterations ("at minimum
    dwell"), one it held lasts longer, and one cut by a random goal (1 %) is shorter (a random
    draw of the same goal, 1 in 9 of them, looks like a longer visit). ``held_by_slope`` is the
    share of iterations staying on the goal whose previous slope (what the selector read) was
    below −``threshold``. Shares are NaN without complete visits.
    """
    goal = np.asarray(goal)
    starts = np.r_[0, np.flatnonzero(np.diff(goal) != 0) + 1]
    lengths = np.diff(np.r_[starts, goal.size])[:-1]
    stays = goal[1:] == goal[:-1]
    shares = {"visits": float(lengths.size),
              "held_by_slope": float(np.mean(goal_slope[:-1][stays] < -threshold)) if stays.any() else np.nan}
    for name, mask in (("at_min_dwell", lengths == min_dwell + 1), ("extended", lengths > min_dwell + 1),
                       ("cut_short", lengths < min_dwell + 1)):
        shares[name] = float(mask.mean()) if lengths.size else np.nan
    return shares


def _symlog_bins(values: np.ndarray, linear_width: float, count: int) -> np.ndarray:
    """Histogram edges even on a symlog axis (linear within ±``linear_width``): even in arcsinh(x / w)."""
    u = np.arcsinh(np.asarray(values, dtype=np.float64) / linear_width)
    return linear_width * np.sinh(np.linspace(min(u.min(), -1.0), max(u.max(), 1.0), count + 1))


def plot_thresholds(metrics: dict[str, np.ndarray], monitor, path: Path, title: str) -> Path:
    """The monitor's slopes against its thresholds, in the run's ``monitor.threshold_units``.

    1. histogram of the scaled MSE-buffer slope at each MSE update (the first, a one-entry
       buffer, left out) with the σ window's ends and 0; 2. histogram of the selected goal's
       scaled slope on goal-directed iterations whose buffer holds a slope, with ±the switch
       threshold; 3. σ against the MSE slope at each update, with the σ map. ±inf slopes (a
       ``slope_noise`` buffer exactly on a line) are counted but not drawn. The x axes are symlog,
    linear within the σ window's width (panels 1, 3) or ±the switch threshold (panel 2), so both
    the thresholds and the tails of the slopes show.
    """
    from pemj.monitor import adaptive_sigma, sigma_window, switch_threshold

    plt = _pyplot()
    units = monitor.threshold_units
    mse_unit, goal_unit = SLOPE_UNITS[units]
    low, high = sigma_window(monitor)
    threshold = switch_threshold(monitor)
    figure, axes = plt.subplots(3, 1, figsize=(8, 10))

    updates = np.flatnonzero(metrics["mse_updated"] == 1)[1:]
    slope, sigma = metrics["mse_slope_scaled"][updates], metrics["sigma"][updates]
    finite = np.isfinite(slope)
    inside = float(np.mean((slope > low) & (slope < high))) if slope.size else np.nan
    axis = axes[0]
    if finite.any():
        axis.hist(slope[finite], bins=_symlog_bins(slope[finite], high - low, 40), color="tab:blue", alpha=0.8)
    axis.set_xscale("symlog", linthresh=high - low)
    for value, style, label in ((low, "--", f"σ window ends ({low:.3g}, {high:.3g})"), (high, "--", None),
                                (0.0, "-", "0")):
        axis.axvline(value, color="tab:red" if style == "--" else "k", ls=style, lw=1, label=label)
    axis.axvspan(low, high, color="tab:red", alpha=0.12)
    note = f"strictly inside the σ window: {100 * inside:.1f} % of {slope.size} MSE updates"
    if (~finite).any():
        note += f"\n{int((~finite).sum())} at ±inf (exact line), not drawn"
    axis.text(0.02, 0.95, note, transform=axis.transAxes, va="top", fontsize=8,
              bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})
    axis.set_xlabel(f"MSE-buffer slope at MSE updates, {mse_unit} (symlog)")
    axis.set_ylabel("MSE updates")
    axis.legend(loc="upper right", fontsize=7)
    axis.set_title(f"{title}: slopes against thresholds ({units} units)")

    goal = np.nan_to_num(metrics["goal"]).astype(int)
    goal_slope = metrics["goal_slope_scaled"]
    n_logged = sum(1 for key in metrics if key.startswith("buffer_goal_"))
    lengths = np.stack([metrics[f"buffer_goal_{g}"] for g in range(n_logged)], axis=1)
    own_length = lengths[np.arange(goal.size), np.clip(goal, 0, n_logged - 1)]
    with_slope = (metrics["random_command"] == 0) & (own_length >= monitor.min_errors_for_slope)
    values = goal_slope[with_slope]
    goal_width = threshold if threshold > 0 else high - low
    axis = axes[1]
    if np.isfinite(values).any():
        axis.hist(values[np.isfinite(values)], bins=_symlog_bins(values[np.isfinite(values)], goal_width, 60),
                  color="tab:green", alpha=0.8)
    axis.set_xscale("symlog", linthresh=goal_width)
    axis.axvline(-threshold, color="tab:red", ls="--", lw=1, label=f"± switch threshold ({threshold:.3g})")
    axis.axvline(threshold, color="tab:red", ls="--", lw=1)
    axis.axvline(0.0, color="k", lw=1)
    visits = goal_visits(goal, goal_slope, threshold, monitor.min_dwell)
    below = float(np.mean(values < -threshold)) if values.size else np.nan
    axis.text(0.02, 0.95,
              f"below −threshold (goal kept): {100 * below:.1f} % of {values.size} iterations\n"
              f"{int(visits['visits'])} complete goal visits: {100 * visits['at_min_dwell']:.0f} % end at the minimum "
              f"dwell ({monitor.min_dwell + 1} it.),\n{100 * visits['extended']:.0f} % held longer by the slope rule, "
              f"{100 * visits['cut_short']:.0f} % cut short by a random goal\n"
              f"staying iterations held by the slope rule: {100 * visits['held_by_slope']:.1f} %",
              transform=axis.transAxes, va="top", fontsize=8, bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})
    axis.set_xlabel(f"selected goal's slope, {goal_unit} (symlog)")
    axis.set_ylabel("goal-directed iterations")
    axis.legend(loc="upper right", fontsize=7)

    axis = axes[2]
    drawn = slope[finite]
    span = high - low
    left = min(low - span, drawn.min() if drawn.size else low)
    right = max(high + span, drawn.max() if drawn.size else high)
    grid = np.unique(np.r_[_symlog_bins(np.array([left, right]), span, 400), low, high, 0.0])
    in_force = "the σ map" if not monitor.fixed_noise else "the σ map (not in force: fixed noise)"
    axis.plot(grid, [adaptive_sigma(x, monitor) for x in grid], color="tab:red", lw=1, label=in_force)
    axis.scatter(drawn, sigma[finite], s=10, color="tab:blue", label="σ after each MSE update", zorder=3)
    axis.axvspan(low, high, color="tab:red", alpha=0.12)
    axis.set_xscale("symlog", linthresh=span)
    axis.set_xlabel(f"MSE-buffer slope, {mse_unit} (symlog)")
    axis.set_ylabel("exploration σ, normalised motor units")
    axis.legend(loc="lower right", fontsize=7)
    for axis in axes:
        axis.grid(alpha=0.3)
    return _save(figure, path)


def monitor_config_of(resolved: dict):
    """The run's :class:`~pemj.config.MonitorConfig` from its config.yaml (old folders: absolute units)."""
    from pemj.config import config_from_dict

    return config_from_dict(resolved).monitor


def plot_exploration(metrics: dict[str, np.ndarray], goals: dict[str, np.ndarray] | None, path: Path,
                     title: str) -> Path:
    plt = _pyplot()
    figure, axis = plt.subplots(figsize=(6.4, 6))
    t = metrics["iteration"]
    points = axis.scatter(metrics["position_x"], metrics["position_y"], c=t, s=3, cmap="viridis", lw=0)
    figure.colorbar(points, ax=axis, label="iteration")
    if goals is not None:
        commands = goals["commands"]
        for g in range(commands.shape[1]):
            axis.plot(commands[:, g, 0], commands[:, g, 1], "-", color="tab:red", lw=0.6, alpha=0.5)
        axis.plot(commands[-1, :, 0], commands[-1, :, 1], "o", color="tab:red", ms=6, label="goals as I(goal), end")
        for g in range(commands.shape[1]):
            axis.annotate(str(g), commands[-1, g], textcoords="offset points", xytext=(4, 4), fontsize=8,
                          color="tab:red")
        axis.legend(loc="upper right", fontsize=8)
    axis.set_xlim(-0.05, 1.05)
    axis.set_ylim(-0.05, 1.05)
    axis.set_aspect("equal")
    axis.set_xlabel("x, normalised (1 = 750 mm)")
    axis.set_ylabel("y, normalised")
    axis.set_title(f"{title}: end of each move")
    return _save(figure, path)


UNIT_SQUARE_MEAN_DISTANCE = (2 + np.sqrt(2) + 5 * np.arcsinh(1)) / 15
"""Mean distance between two independent uniform points of the unit square, ≈ 0.5214 (the classical
square line picking constant, (2 + √2 + 5 ln(1 + √2)) / 15): I(goal) spread over the whole motor range."""


def mean_pairwise_distance(points: np.ndarray) -> np.ndarray:
    """(n_checkpoints,) mean Euclidean distance over the unordered pairs of (n_checkpoints, n, d) points."""
    points = np.asarray(points, dtype=np.float64)
    upper = np.triu_indices(points.shape[1], k=1)
    distances = np.linalg.norm(points[:, :, None, :] - points[:, None, :, :], axis=-1)
    return distances[:, upper[0], upper[1]].mean(axis=1)


def plot_goal_spread(goals: dict[str, np.ndarray], path: Path, title: str, motor_range_mm: float | None = None,
                     code_reference: float | None = None) -> Path:
    """Mean pairwise distance of the goal codes and of I(goal) at each checkpoint of goals.npz.

    ``motor_range_mm``: I(goal) in mm (normalised units if None). ``code_reference``: a code
    distance drawn dashed, e.g. run.json's ``reference.code_pair_distance`` (random test-code pairs).
    """
    plt = _pyplot()
    figure, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    t = goals["iterations"]
    axes[0].plot(t, mean_pairwise_distance(goals["goals"]), "o-", ms=3, lw=1, label="goal codes")
    if code_reference is not None:
        axes[0].axhline(code_reference, color="k", ls="--", lw=0.8,
                        label=f"random pairs of test codes ({code_reference:.3g})")
    axes[0].set_ylabel("mean pairwise distance,\ncode units (Euclidean, 32-D)")
    scale, unit = (motor_range_mm, "mm") if motor_range_mm else (1.0, "normalised motor units")
    axes[1].plot(t, scale * mean_pairwise_distance(goals["commands"]), "o-", ms=3, lw=1, color="tab:red",
                 label="I(goal), clipped to the motor range")
    axes[1].axhline(scale * UNIT_SQUARE_MEAN_DISTANCE, color="k", ls="--", lw=0.8,
                    label=f"uniform random pairs over the motor square "
                          f"({scale * UNIT_SQUARE_MEAN_DISTANCE:.3g} {unit})")
    axes[1].set_ylabel(f"mean pairwise distance,\n{unit}")
    axes[1].set_xlabel("iteration (goals.npz checkpoints)")
    for axis in axes:
        axis.set_ylim(bottom=0)
        axis.grid(alpha=0.3)
        axis.legend(loc="best", fontsize=7)
    n_goals = goals["goals"].shape[1]
    axes[0].set_title(f"{title}: spread of the {n_goals} goals")
    return _save(figure, path)


def _code_pair_reference(info: dict) -> float | None:
    """run.json's ``reference.code_pair_distance`` (nested or as a dotted key), if present."""
    reference = info.get("reference")
    value = reference.get("code_pair_distance") if isinstance(reference, dict) else None
    if value is None:
        value = info.get("reference.code_pair_distance")
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def write_gif(video: dict[str, np.ndarray], path: Path) -> Path:
    import imageio.v2 as imageio

    frames = np.repeat(np.repeat(video["frames"], GIF_SCALE, axis=1), GIF_SCALE, axis=2)
    # imageio's pillow writer reads ``duration`` in milliseconds: in seconds the delay rounded to 0
    imageio.mimsave(path, list(frames), duration=GIF_FRAME_SECONDS * 1000.0, loop=0)
    return path


def plot_run(folder: str | Path) -> list[Path]:
    """Every figure of the run in ``folder``; returns the paths written."""
    log = RunLog(folder)
    info = log.read_info()
    metrics = log.read_metrics()
    out = Path(folder) / "figures"
    out.mkdir(exist_ok=True)
    title = f"{Path(folder).name} (seed {info.get('seed')})"
    n_goals = sum(1 for key in metrics if key.startswith("slope_goal_"))
    written = [
        plot_mse(metrics, out / "mse.png", title, info.get("reference")),
        plot_dynamics(metrics, out / "dynamics.png", title),
        plot_goals(metrics, out / "goals.png", title, n_goals),
        plot_valence(metrics, out / "valence.png", title),
        plot_thresholds(metrics, monitor_config_of(log.read_config()), out / "thresholds.png", title),
        plot_exploration(metrics, log.load_arrays(GOALS_FILE), out / "exploration.png", title),
    ]
    goal_history = log.load_arrays(GOALS_FILE)
    if goal_history is not None:
        motor_range_mm = float((log.read_config().get("sim") or {}).get("motor_range_mm", 0.0)) or None
        written.append(plot_goal_spread(goal_history, out / "goal_spread.png", title, motor_range_mm,
                                        _code_pair_reference(info)))
    video = log.load_arrays(VIDEO_FILE)
    if video is not None:
        written.append(write_gif(video, out / "camera.gif"))
    return written
