"""Figures of one run, made from what the run wrote to disk. The only importer of matplotlib.

``pemj plot RUN_DIR`` writes into ``RUN_DIR/figures/``:

* ``mse.png`` – forward and inverse test-set MSE per iteration (paper Figs. mse_fwd / mse_inv);
* ``dynamics.png`` – movement amplitude, σ, MSE slope and goal-buffer size B (paper Fig. slopes);
* ``goals.png`` – selected goal over time and each goal's error slope (paper Fig. goal_buffer);
* ``valence.png`` – the emotional read-out: system valence and the selected goal's valence;
* ``exploration.png`` – where the camera went, with the goals as I(goal) at each checkpoint;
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


def plot_mse(metrics: dict[str, np.ndarray], path: Path, title: str) -> Path:
    plt = _pyplot()
    figure, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    t = metrics["iteration"]
    for axis, key, label in ((axes[0], "forward_mse", "forward model"), (axes[1], "inverse_mse", "inverse model")):
        axis.plot(t, metrics[key], lw=0.8)
        axis.set_ylabel(f"MSE, {label}")
        axis.grid(alpha=0.3)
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


def write_gif(video: dict[str, np.ndarray], path: Path) -> Path:
    import imageio.v2 as imageio

    frames = np.repeat(np.repeat(video["frames"], GIF_SCALE, axis=1), GIF_SCALE, axis=2)
    imageio.mimsave(path, list(frames), duration=GIF_FRAME_SECONDS, loop=0)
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
        plot_mse(metrics, out / "mse.png", title),
        plot_dynamics(metrics, out / "dynamics.png", title),
        plot_goals(metrics, out / "goals.png", title, n_goals),
        plot_valence(metrics, out / "valence.png", title),
        plot_exploration(metrics, log.load_arrays(GOALS_FILE), out / "exploration.png", title),
    ]
    video = log.load_arrays(VIDEO_FILE)
    if video is not None:
        written.append(write_gif(video, out / "camera.gif"))
    return written
