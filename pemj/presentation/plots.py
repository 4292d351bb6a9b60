"""Figures of one run, made from what the run wrote to disk. The only importer of matplotlib.

``pemj plot RUN_DIR`` writes into ``RUN_DIR/figures/``:

* ``mse.png`` – forward and inverse test-set MSE per iteration (paper Figs. mse_fwd / mse_inv);
* ``dynamics.png`` – movement amplitude, σ, MSE slope and goal-buffer size B (paper Fig. slopes), the
  slope against the σ window and the sign line that sets B;
* ``goals.png`` – selected goal over time and each goal's error slope against the switch threshold, on
  one scale (paper Fig. goal_buffer);
* ``valence.png`` – the emotional read-out: system valence and the selected goal's valence;
* ``thresholds.png`` – MSE and goal slopes against the σ window and the switch threshold, σ
  against the MSE slope, in the run's ``monitor.threshold_units``, with how goal visits end;
* ``exploration.png`` – where the camera went, with the goals as I(goal) at each checkpoint;
* ``goal_spread.png`` – how far apart the goals are at each checkpoint: mean pairwise distance of the
  goal codes and of I(goal), in mm (from goals.npz; a collapse of the moving goals shows here);
* ``camera.gif`` – the camera view during the run, each frame captioned with its iteration and the
  gantry's position in mm (imageio; captions drawn by matplotlib).

Slopes are drawn in the run's ``monitor.threshold_units``, the units its thresholds are in; σ and
positions in normalised command units, where 1 is ``sim.motor_range_mm``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pemj.common.errors import PemjError
from pemj.experiment.runlog import GOALS_FILE, VIDEO_FILE, RunLog, desk_points

FIGURE_DPI = 110
GIF_FRAME_SECONDS = 0.08
GIF_SCALE = 4
"""Each 64×64 frame is enlarged 4× (nearest) in the GIF, to 256×256, so that it and its caption can be read."""
GIF_CAPTION_PX = 40
"""Height of the black caption strip under each GIF frame: two lines of 9-point text at 100 dpi."""
ROBUST_PERCENTILES = (2.0, 98.0)
"""A slope panel's y-axis spans these percentiles of its values (widened to keep its thresholds in view):
the first MSE updates' spike, a few percent of a run's updates, is left off the axis and counted."""


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(figure, path: Path) -> Path:
    if figure.get_layout_engine() is None:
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


def plot_mse(metrics: dict[str, np.ndarray], path: Path, title: str, reference: dict | None = None,
             code_size: int = 32, motor_range_mm: float = 750.0, test_size: int | None = None) -> Path:
    """Forward and inverse test-set MSE per iteration, with the run's reference levels (run.json) when it
    has them; the y-axis starts at 0 and leaves out the first iterations' spike.

    The MSE is the squared error summed over the output's dimensions (``code_size`` code dimensions for
    F, the 2 motor axes for I, in normalised command units of ``motor_range_mm``), averaged over the
    ``test_size`` test views (:meth:`pemj.learning.training.OnlineLearner.evaluate`)."""
    plt = _pyplot()
    figure, axes = plt.subplots(2, 1, figsize=(10, 6.4), sharex=True, layout="constrained")
    t = metrics["iteration"]
    reference = reference or {}
    units = {"forward_mse": f"code units², summed\nover the {code_size} code dimensions",
             "inverse_mse": f"normalised command units²\n(× {motor_range_mm:g} mm)², summed over the actuators"}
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
        top = 1.1 * max([float(finite.max()) if finite.size else 1.0] + levels)
        axis.set_ylim(0.0, top)
        off = _draw_off_axis(axis, t, values, 0.0, top, "C0")
        if off:
            peak = float(np.nanmax(values))
            axis.text(0.99, 0.96, f"{off} early iterations lie above the axis (▲), up to {peak:.3g}",
                      transform=axis.transAxes, va="top", ha="right", fontsize=8, color="C0")
        axis.set_ylabel(f"test-set MSE\n({units[key]})")
        axis.grid(alpha=0.3)
        axis.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    views = f"the {test_size} test views" if test_size else "the test views"
    axes[0].set_title(f"{title}\nhow well F (position → code) and I (code → position) predict {views}, "
                      f"per iteration", fontsize=10)
    axes[1].set_xlabel("iteration")
    return _save(figure, path)


def robust_range(values: np.ndarray, levels: tuple[float, ...] | list[float] = (),
                 percentiles: tuple[float, float] = ROBUST_PERCENTILES, margin: float = 0.1) -> tuple[float, float]:
    """Y-limits (bottom, top) that span ``percentiles`` of the finite ``values`` and every one of ``levels``
    (thresholds to keep in view), widened by ``margin`` of that span on each side; ±inf and NaN are ignored."""
    values = np.asarray(values, dtype=np.float64)
    finite = values[np.isfinite(values)]
    ends = [float(level) for level in levels] + (np.percentile(finite, percentiles).tolist() if finite.size else [])
    if not ends:
        return -1.0, 1.0
    low, high = min(ends), max(ends)
    span = high - low if high > low else max(abs(high), 1e-12)
    return low - margin * span, high + margin * span


def _draw_off_axis(axis, t: np.ndarray, values: np.ndarray, bottom: float, top: float, color: str) -> int:
    """Mark the ``values`` outside [bottom, top] with ▲/▼ at the axis' edge; returns how many there are."""
    above, below = values > top, values < bottom
    for mask, edge, marker in ((above, top, "^"), (below, bottom, "v")):
        if mask.any():  # an empty unclipped line would upset tight_layout
            axis.plot(t[mask], np.full(mask.sum(), edge), marker, ms=3, color=color, clip_on=False, zorder=4)
    return int(above.sum() + below.sum())


def _off_axis_note(count: int, total: int, values: np.ndarray, what: str) -> str:
    if not count:
        return ""
    finite = values[np.isfinite(values)]
    extremes = f"; all lie in [{finite.min():.3g}, {finite.max():.3g}]" if finite.size else ""
    return f"{count} of {total} {what} off the axis, at ▲/▼{extremes}"


def plot_dynamics(metrics: dict[str, np.ndarray], path: Path, title: str, monitor,
                  motor_range_mm: float = 750.0) -> Path:
    """Movement amplitude (mm), σ (normalised command units, right axis in mm), the MSE-buffer slope that σ
    reads (in ``monitor.threshold_units``) against the σ window and the sign line that sets B, and B.

    The slope axis spans :data:`ROBUST_PERCENTILES` of the slopes at MSE updates (the first, a one-entry
    buffer, left out) and the thresholds; updates beyond it are marked at its edge and counted.
    """
    from matplotlib.ticker import MaxNLocator

    from pemj.motivation.monitor import sigma_window

    plt = _pyplot()
    figure, axes = plt.subplots(4, 1, figsize=(8, 10), sharex=True)
    t = metrics["iteration"]
    directed = metrics["random_command"] == 0
    amplitude = np.where(directed, metrics["amplitude_mm"], np.nan)
    low, median, high = running_quantiles(amplitude)
    axes[0].fill_between(t, low, high, color="tab:blue", alpha=0.2, lw=0,
                         label=f"goal-directed: 10-90 % of the last {RUNNING_WINDOW} iterations")
    axes[0].plot(t, median, lw=0.9, color="tab:blue", label=f"goal-directed: running median ({RUNNING_WINDOW})")
    axes[0].plot(t[~directed], metrics["amplitude_mm"][~directed], ".", ms=2, color="tab:orange",
                 label="random command")
    axes[0].set_ylabel("movement amplitude, mm\n(command to command)")
    axes[0].legend(loc="upper right", fontsize=7)

    noise = f"fixed σ = {monitor.fixed_sigma:g}" if monitor.fixed_noise else \
        f"adaptive σ in [{monitor.sigma_min:g}, {monitor.sigma_max:g}]"
    axes[1].plot(t, metrics["sigma"], lw=0.8, label=noise)
    axes[1].set_ylabel(f"exploration σ, normalised\ncommand units (× {motor_range_mm:g} mm)")
    axes[1].secondary_yaxis("right", functions=(lambda s: s * motor_range_mm, lambda mm: mm / motor_range_mm)) \
        .set_ylabel("σ, mm")
    axes[1].legend(loc="best", fontsize=7)

    axis = axes[2]
    low, high = sigma_window(monitor)
    slope = metrics["mse_slope_scaled"]
    updates = np.flatnonzero(metrics["mse_updated"] == 1)[1:]
    bottom, top = robust_range(slope[updates], (low, high, 0.0))
    in_force = " (not in force: fixed noise)" if monitor.fixed_noise else ""
    axis.axhspan(low, high, color="tab:red", alpha=0.12, lw=0)
    axis.axhline(low, color="tab:red", ls="--", lw=0.8,
                 label=f"σ window {low:.3g} … {high:.3g}: σ_min below, σ_max above{in_force}")
    axis.axhline(high, color="tab:red", ls="--", lw=0.8)
    axis.axhline(0.0, color="k", lw=0.8, label="sign line: B grows above, shrinks below")
    axis.plot(t, np.clip(slope, bottom, top), lw=0.8, color="tab:blue", label="slope at the last MSE update")
    off = _draw_off_axis(axis, t[updates], slope[updates], bottom, top, "tab:blue")
    axis.set_ylim(bottom, top)
    axis.set_ylabel(f"MSE-buffer slope,\n{SLOPE_UNITS[monitor.threshold_units][0]}", fontsize=9)
    axis.legend(loc="best", fontsize=7)
    note = _off_axis_note(off, updates.size, slope[updates], "MSE updates")
    if note:
        axis.text(0.01, 0.97, note, transform=axis.transAxes, va="top", fontsize=7,
                  bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})

    axes[3].plot(t, metrics["buffer_size"], lw=0.8)
    axes[3].set_ylabel("goal-buffer size B,\nerrors kept per goal")
    axes[3].yaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
    axes[3].set_xlabel("iteration")
    for axis in axes:
        axis.grid(alpha=0.3)
    axes[0].set_title(f"{title}\nexploration: movement amplitude, σ, the MSE-buffer slope "
                      f"({monitor.threshold_units} units) and B", fontsize=10)
    return _save(figure, path)


def goal_scaled_slopes(metrics: dict[str, np.ndarray], monitor) -> np.ndarray:
    """Every goal's slope in ``monitor.threshold_units`` after each iteration, (n_iterations, n_goals) float64.

    This is what the goal selector compares with the switch threshold and ranks. metrics.csv logs it
    only for the selected goal (``goal_slope_scaled``); for every goal it is rebuilt from the goal
    errors and each buffer's length: goal g's buffer after iteration t holds the last
    ``buffer_goal_g[t]`` errors of the goal-directed iterations ≤ t on g (FIFO), its reference is
    the run's first goal error, and a buffer shorter than ``min_errors_for_slope`` reads 0, as in
    :class:`~pemj.motivation.monitor.GoalErrorBuffers`. In absolute units these are the ``slope_goal_g`` columns.
    """
    from pemj.motivation.monitor import scaled_slope

    n_goals = sum(1 for key in metrics if key.startswith("slope_goal_"))
    units = monitor.threshold_units
    if units == "absolute":
        return np.stack([metrics[f"slope_goal_{g}"] for g in range(n_goals)], axis=1)
    errors = metrics["goal_error"]
    directed = (metrics["random_command"] == 0) & np.isfinite(errors)
    first = np.flatnonzero(directed)
    reference = float(errors[first[0]]) if first.size else None
    goal = np.nan_to_num(metrics["goal"]).astype(int)
    history: list[list[float]] = [[] for _ in range(n_goals)]
    lengths = np.stack([metrics[f"buffer_goal_{g}"] for g in range(n_goals)], axis=1).astype(int)
    slopes = np.zeros((goal.size, n_goals))
    current = np.zeros(n_goals)
    seen: list[tuple[int, int] | None] = [None] * n_goals
    for t in range(goal.size):
        if directed[t]:
            history[goal[t]].append(float(errors[t]))
        for g in range(n_goals):
            state = (len(history[g]), int(lengths[t, g]))
            if state != seen[g]:  # the buffer changed: an error was added or B trimmed it
                buffer = history[g][max(state[0] - state[1], 0):]
                current[g] = scaled_slope(buffer, units, reference) if state[1] >= monitor.min_errors_for_slope \
                    else 0.0
                seen[g] = state
        slopes[t] = current
    return slopes


def plot_goals(metrics: dict[str, np.ndarray], path: Path, title: str, monitor, n_goals: int = 9) -> Path:
    """The selected goal over time (every goal ticked), the selected goal's error slope in
    ``monitor.threshold_units`` (what the selector reads, :func:`goal_scaled_slopes`) against −the switch
    threshold, and a small panel per goal with its slope, selected or not.

    The slope axes are symmetric-logarithmic, linear within ± the threshold and logarithmic beyond it, so every
    slope is drawn (none is clipped) and the keep-or-switch band near the threshold stays readable.
    """
    from pemj.motivation.monitor import switch_threshold

    plt = _pyplot()
    from matplotlib.patches import Rectangle
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    columns = int(np.ceil(np.sqrt(n_goals)))
    rows = int(np.ceil(n_goals / columns))
    figure = plt.figure(figsize=(11, 4.2 + 2.0 * rows), layout="constrained")
    grid = figure.add_gridspec(2 + rows, columns, height_ratios=[1.2, 1.6] + [1.0] * rows)
    t = metrics["iteration"]
    threshold = switch_threshold(monitor)
    slopes = goal_scaled_slopes(metrics, monitor)
    has_slope = np.stack([metrics[f"buffer_goal_{g}"] >= monitor.min_errors_for_slope for g in range(n_goals)],
                         axis=1)
    shown = np.where(has_slope, slopes, np.nan)
    goal = np.clip(np.nan_to_num(metrics["goal"]).astype(int), 0, n_goals - 1)
    own = shown[np.arange(t.size), goal]
    finite = shown[np.isfinite(shown)]
    reach = max(float(np.abs(finite).max()) if finite.size else 1.0, 2 * threshold)
    goal_unit = SLOPE_UNITS[monitor.threshold_units][1]

    def slope_axis(axis) -> None:
        axis.set_yscale("symlog", linthresh=threshold)
        axis.set_ylim(-1.1 * reach, 1.1 * reach)
        axis.yaxis.set_major_locator(FixedLocator(symlog_ticks(threshold, 1.1 * reach)))
        axis.yaxis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
        axis.yaxis.set_minor_locator(NullLocator())
        axis.axhspan(-1.1 * reach, -threshold, color="tab:green", alpha=0.08, lw=0)
        axis.axhline(-threshold, color="tab:red", ls="--", lw=0.8)
        axis.axhline(0.0, color="k", lw=0.4)
        axis.grid(alpha=0.25)

    selected_axis = figure.add_subplot(grid[0, :])
    selected_axis.plot(t, metrics["goal"], ".", ms=1.5)
    selected_axis.set_ylim(-0.5, n_goals - 0.5)
    selected_axis.set_yticks(range(n_goals))
    selected_axis.tick_params(axis="y", labelsize=7)
    selected_axis.set_ylabel("selected goal")
    selected_axis.set_title(f"{title}\nthe selected goal, and the goals' error slopes ({goal_unit})\nagainst the "
                            f"switch threshold: a goal is kept while its slope is below −{threshold:.3g} (green band)",
                            fontsize=10)
    own_axis = figure.add_subplot(grid[1, :], sharex=selected_axis)
    slope_axis(own_axis)
    own_axis.plot(t, own, ".", ms=1.5, color="tab:blue", label="the selected goal's slope")
    own_axis.plot([], [], color="tab:red", ls="--", lw=0.8, label=f"switch threshold ({-threshold:.3g})")
    own_axis.add_patch(Rectangle((0, 0), 0, 0, color="tab:green", alpha=0.25, lw=0,
                                 label=f"a goal is kept while its slope is here (below {-threshold:.3g})"))
    own_axis.set_ylabel("selected goal's\nslope (symlog)")
    own_axis.legend(loc="upper right", fontsize=8)
    for g in range(n_goals):
        axis = figure.add_subplot(grid[2 + g // columns, g % columns], sharex=selected_axis)
        slope_axis(axis)
        selected = goal == g
        axis.plot(t, shown[:, g], lw=0.5, color="0.55")
        axis.plot(t[selected], shown[selected, g], ".", ms=1.2, color="tab:blue")
        axis.set_title(f"goal {g}: selected {selected.mean():.0%} of the time", fontsize=8)
        axis.tick_params(labelsize=7)
        if g // columns == rows - 1:
            axis.set_xlabel("iteration", fontsize=8)
    low, high = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 0.0)
    figure.supxlabel(f"grey: a goal's slope while another is selected; blue: while it is selected; a slope "
                     f"needs {monitor.min_errors_for_slope} errors in its buffer. Slopes range over [{low:.3g}, "
                     f"{high:.3g}]: none is cut off.", fontsize=8)
    return _save(figure, path)


RUNNING_WINDOW = 100
"""Iterations of the running median (and 10-90 % band) that the valence and dynamics figures draw."""


def running_quantiles(values: np.ndarray, window: int = RUNNING_WINDOW,
                      quantiles: tuple[float, ...] = (0.1, 0.5, 0.9)) -> np.ndarray:
    """(len(quantiles), n) quantiles of the trailing ``window`` finite values at each iteration (fewer at the
    start; NaN where none is finite)."""
    values = np.asarray(values, dtype=np.float64)
    padded = np.r_[np.full(window - 1, np.nan), values]
    windows = np.lib.stride_tricks.sliding_window_view(padded, window)
    out = np.full((len(quantiles), values.size), np.nan)
    has = np.isfinite(windows).any(axis=1)
    if has.any():
        out[:, has] = np.nanquantile(windows[has], quantiles, axis=1)
    return out


def plot_valence(metrics: dict[str, np.ndarray], path: Path, title: str, monitor=None) -> Path:
    """System valence (from the MSE-buffer slope) and the selected goal's (from its buffer's slope), unitless
    in (−1, 1): tanh(−slope / scale), the slope and ``monitor``'s valence scale in its threshold units.

    The system valence changes only when the MSE buffer does, so it is drawn as steps; the selected goal's
    changes every iteration, so it is drawn as its running median over :data:`RUNNING_WINDOW` iterations with
    the 10-90 % band, and the goal switches are ticked along the top."""
    from pemj.motivation.monitor import valence_scale

    plt = _pyplot()
    figure, axes = plt.subplots(2, 1, figsize=(9, 5.4), sharex=True, layout="constrained")
    t = metrics["iteration"]
    system = metrics["valence_system"]
    axes[0].fill_between(t, 0, system, where=system >= 0, color="tab:green", lw=0, alpha=0.6, step="post")
    axes[0].fill_between(t, 0, system, where=system < 0, color="tab:red", lw=0, alpha=0.6, step="post")
    axes[0].set_ylabel("system valence\n(MSE slope)")
    goal_valence = metrics["valence_goal"]
    low, median, high = running_quantiles(goal_valence)
    axes[1].fill_between(t, low, high, color="0.6", alpha=0.35, lw=0,
                         label=f"10-90 % of the last {RUNNING_WINDOW} iterations")
    axes[1].plot(t, median, color="k", lw=0.9, label=f"running median ({RUNNING_WINDOW} iterations)")
    axes[1].fill_between(t, 0, median, where=median >= 0, color="tab:green", lw=0, alpha=0.4)
    axes[1].fill_between(t, 0, median, where=median < 0, color="tab:red", lw=0, alpha=0.4)
    goal = np.nan_to_num(metrics["goal"])
    switches = t[1:][np.diff(goal) != 0]
    if switches.size:
        axes[1].plot(switches, np.full(switches.size, 1.0), "|", ms=6, color="tab:purple", clip_on=False,
                     label=f"goal switches ({switches.size})")
    axes[1].set_ylabel("selected goal's\nvalence (its slope)")
    axes[1].legend(loc="lower right", fontsize=7, ncol=3)
    for axis in axes:
        axis.set_ylim(-1.05, 1.05)
        axis.grid(alpha=0.3)
    scale = f"; tanh(−slope / {valence_scale(monitor):.3g}), slope in {monitor.threshold_units} units" \
        if monitor is not None else ""
    axes[0].set_title(f"{title}\nvalence, unitless in (−1, 1): > 0 (green) while the error falls{scale}", fontsize=9)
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


def plot_thresholds(metrics: dict[str, np.ndarray], monitor, path: Path, title: str,
                    motor_range_mm: float = 750.0) -> Path:
    """The monitor's slopes against its thresholds, in the run's ``monitor.threshold_units``.

    1. histogram of the scaled MSE-buffer slope at each MSE update (the first, a one-entry
       buffer, left out) with the σ window's ends and 0; 2. histogram of the selected goal's
       scaled slope on goal-directed iterations whose buffer holds a slope, with ±the switch
       threshold; 3. σ against the MSE slope at each update, with the σ map. ±inf slopes (a
       ``slope_noise`` buffer exactly on a line) are counted but not drawn. The x axes are symlog,
    linear within the σ window's width (panels 1, 3) or ±the switch threshold (panel 2), so both
    the thresholds and the tails of the slopes show.
    """
    from pemj.motivation.monitor import adaptive_sigma, sigma_window, switch_threshold

    plt = _pyplot()
    units = monitor.threshold_units
    mse_unit, goal_unit = SLOPE_UNITS[units]
    low, high = sigma_window(monitor)
    threshold = switch_threshold(monitor)
    figure, axes = plt.subplots(3, 1, figsize=(8.5, 11.5), layout="constrained")

    updates = np.flatnonzero(metrics["mse_updated"] == 1)[1:]
    slope, sigma = metrics["mse_slope_scaled"][updates], metrics["sigma"][updates]
    finite = np.isfinite(slope)
    inside = float(np.mean((slope > low) & (slope < high))) if slope.size else np.nan
    axis = axes[0]
    if finite.any():
        axis.hist(slope[finite], bins=_symlog_bins(slope[finite], high - low, 40), color="tab:blue", alpha=0.8)
    window_scale = 2.0 * (high - low)  # the σ window and as much again on either side are linear
    axis.set_xscale("symlog", linthresh=window_scale)
    for value, style, label in ((low, "--", f"σ window ends ({low:.3g}, {high:.3g})"), (high, "--", None),
                                (0.0, "-", "0")):
        axis.axvline(value, color="tab:red" if style == "--" else "k", ls=style, lw=1, label=label)
    axis.axvspan(low, high, color="tab:red", alpha=0.12)
    note = f"strictly inside the σ window: {100 * inside:.1f} % of {slope.size} MSE updates"
    if (~finite).any():
        note += f"\n{int((~finite).sum())} at ±inf (exact line), not drawn"
    axis.set_xlabel(f"MSE-buffer slope at MSE updates, {mse_unit} (symlog: linear within ±{window_scale:.3g})"
                    f"\n{note}")
    axis.set_ylabel("MSE updates")
    axis.legend(loc="upper right", fontsize=7)
    axis.set_title(f"{title}\nthe monitor's slopes against its thresholds ({units} units)", fontsize=10)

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
    axis.axvline(-threshold, color="tab:red", ls="--", lw=1,
                 label=f"−switch threshold ({-threshold:.3g}): left of it the goal is kept")
    axis.axvspan(axis.get_xlim()[0], -threshold, color="tab:green", alpha=0.08, lw=0)
    axis.axvline(0.0, color="k", lw=1)
    visits = goal_visits(goal, goal_slope, threshold, monitor.min_dwell)
    below = float(np.mean(values < -threshold)) if values.size else np.nan
    import textwrap

    axis.set_xlabel(f"selected goal's slope, {goal_unit} (symlog: linear within ±{goal_width:.3g})\n" + textwrap.fill(
        f"below −threshold (goal kept): {100 * below:.1f} % of {values.size} iterations; "
        f"{int(visits['visits'])} complete goal visits: {100 * visits['at_min_dwell']:.0f} % end at the minimum dwell "
        f"({monitor.min_dwell + 1} iterations: the one that chose the goal and min_dwell = {monitor.min_dwell} more), "
        f"{100 * visits['extended']:.0f} % held longer by the slope rule, {100 * visits['cut_short']:.0f} % cut short "
        f"by a random goal; staying iterations held by the slope rule: {100 * visits['held_by_slope']:.1f} %", 110),
        fontsize=8)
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
    axis.set_xscale("symlog", linthresh=2.0 * span)
    axis.set_xlabel(f"MSE-buffer slope, {mse_unit} (symlog: linear within ±{2.0 * span:.3g})")
    axis.set_ylabel(f"exploration σ, normalised\ncommand units (× {motor_range_mm:g} mm)")
    axis.legend(loc="lower right", fontsize=7)
    for axis in axes:
        axis.grid(alpha=0.3)
    return _save(figure, path)


def monitor_config_of(resolved: dict):
    """The run's :class:`~pemj.common.config.MonitorConfig` from its config.yaml (old folders: absolute units)."""
    from pemj.common.config import config_from_dict

    return config_from_dict(resolved).monitor


LABEL_GAP = 0.045
"""Least distance between two goal labels' centres on ``exploration.png``, normalised units: a digit of
8-point text is about 12 px and the 1.1-unit-wide map about 400 px (≈ 0.033 units), plus a margin."""
MARKER_CLEARANCE = 0.035
"""Least distance from a goal label's centre to any goal marker (radius 3 pt ≈ 5 px), normalised units."""


def spread_labels(points: np.ndarray, gap: float = LABEL_GAP, clearance: float = MARKER_CLEARANCE,
                  bounds: tuple[float, float] = (-0.03, 1.03), steps: int = 500) -> np.ndarray:
    """Label centres (n, 2) near ``points`` (n, 2) with no two closer than ``gap`` and none closer than
    ``clearance`` to any point: each label starts ``gap`` from its point in its own direction (evenly
    spread angles, so coincident points part), then overlapping labels and labels over points push
    apart, ``steps`` times, within ``bounds``. Deterministic: no random draw."""
    points = np.asarray(points, dtype=np.float64)
    n = points.shape[0]
    angles = 2 * np.pi * np.arange(n) / max(n, 1) + np.pi / 4
    directions = np.c_[np.cos(angles), np.sin(angles)]
    labels = np.clip(points + gap * directions, *bounds)
    tie = directions[:, None, :] - directions[None, :, :]   # parts labels that sit exactly on each other

    def push(difference: np.ndarray, fallback: np.ndarray, least: float) -> np.ndarray:
        distance = np.linalg.norm(difference, axis=-1, keepdims=True)
        difference = np.where(distance > 1e-12, difference, fallback)
        unit = difference / np.linalg.norm(difference, axis=-1, keepdims=True).clip(1e-12)
        return (np.clip(least - distance, 0.0, None) * unit).sum(axis=1)

    for _ in range(steps):  # a label's own entry (difference 0, tie 0) pushes nothing
        apart = push(labels[:, None, :] - labels[None, :, :], tie, gap) / 2
        away = push(labels[:, None, :] - points[None, :, :], directions[:, None, :], clearance)
        labels = np.clip(labels + apart + away, *bounds)
    return labels


def goal_desk_points(goals: dict[str, np.ndarray], motor_range_mm: float) -> np.ndarray:
    """Where the camera would look at I(goal), (checkpoints, goals, 2) in units of ``motor_range_mm``: goals.npz's
    ``looks_mm`` / ``motor_range_mm``, or its commands themselves on a gantry run from before the bodies."""
    if "looks_mm" in goals:
        return goals["looks_mm"] / motor_range_mm
    return goals["commands"][..., :2]


def symlog_ticks(linear_width: float, reach: float) -> list[float]:
    """Ticks for a symlog axis linear within ±``linear_width`` and spanning ±``reach``: 0, ±the linear width (the
    threshold drawn there), and ±powers of ten beyond it, as plain numbers (matplotlib's own labels read
    "10^0, 0, −10^0" near zero)."""
    ticks = {0.0, linear_width, -linear_width}
    power = 10.0 ** np.ceil(np.log10(linear_width * 1.5))
    while power <= reach:
        ticks |= {power, -power}
        power *= 10.0
    return sorted(ticks)


def plot_exploration(metrics: dict[str, np.ndarray], goals: dict[str, np.ndarray] | None, path: Path,
                     title: str, motor_range_mm: float = 750.0) -> Path:
    """Where the camera looked at the end of each move (colour: iteration), and where it would look at I(goal)
    at each goals.npz checkpoint (a path per goal, the last one marked and labelled, labels kept apart by
    :func:`spread_labels`), over the desk in units of ``motor_range_mm`` (on the gantry: its normalised
    command units, where the carriage stood)."""
    plt = _pyplot()
    figure, axis = plt.subplots(figsize=(7.4, 7.6), layout="constrained")
    t = metrics["iteration"]
    x, y = desk_points(metrics, motor_range_mm)
    points = axis.scatter(x, y, c=t, s=3, cmap="viridis", lw=0,
                          label="where the camera looked after a move (colour: its iteration)")
    figure.colorbar(points, ax=axis, label="iteration", shrink=0.8, pad=0.04)
    low, high = -0.05, 1.05
    if goals is not None:
        clamped = bool(np.any((goals["commands"][0] <= 0.0) | (goals["commands"][0] >= 1.0)))
        commands = goal_desk_points(goals, motor_range_mm)
        low, high = min(low, float(np.nanmin(commands)) - 0.05), max(high, float(np.nanmax(commands)) + 0.05)
        n_checkpoints, n_goals = commands.shape[:2]
        for g in range(n_goals):
            axis.plot(commands[:, g, 0], commands[:, g, 1], "-", color="tab:red", lw=0.6, alpha=0.5,
                      label=f"goal paths: I(goal) at {n_checkpoints} checkpoints" if g == 0 else None)
        axis.plot(commands[0, :, 0], commands[0, :, 1], "x", color="tab:red", ms=4, mew=0.8, clip_on=False,
                  label=f"I(goal), first checkpoint (iteration {int(goals['iterations'][0])})"
                        + ("; some clamped to the command range" if clamped else ""))
        axis.plot(commands[-1, :, 0], commands[-1, :, 1], "o", color="tab:red", ms=6,
                  label=f"I(goal), last checkpoint (iteration {int(goals['iterations'][-1])})")
        for g, place in enumerate(spread_labels(commands[-1])):
            axis.annotate(str(g), commands[-1, g], xytext=place, textcoords="data", fontsize=8, color="darkred",
                          ha="center", va="center", zorder=5,
                          bbox={"boxstyle": "round,pad=0.1", "facecolor": "white", "alpha": 0.85, "lw": 0},
                          arrowprops={"arrowstyle": "-", "color": "darkred", "lw": 0.7, "shrinkA": 4, "shrinkB": 0})
    figure.legend(*axis.get_legend_handles_labels(), loc="outside lower center", ncol=1, fontsize=7, frameon=False)
    low, high = min(low, float(np.nanmin(np.concatenate([x, y]))) - 0.05), max(high, float(np.nanmax(
        np.concatenate([x, y]))) + 0.05)
    axis.set_xlim(low, high)
    axis.set_ylim(low, high)
    axis.set_aspect("equal")
    axis.set_xlabel(f"x where the camera looks, units of {motor_range_mm:g} mm (the gantry's command units)")
    axis.set_ylabel("y where the camera looks, same units")
    to_mm = (lambda p: p * motor_range_mm, lambda mm: mm / motor_range_mm)
    axis.secondary_xaxis("top", functions=to_mm).set_xlabel("x, mm", fontsize=8)
    axis.secondary_yaxis("right", functions=to_mm).set_ylabel("y, mm", fontsize=8, labelpad=6)
    figure.suptitle(f"{title}\nwhere the camera looked after each move,\nand where the inverse model I sends each "
                    "goal", fontsize=10)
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
    axes[0].set_ylabel(f"mean pairwise distance,\ncode units (Euclidean, {goals['goals'].shape[2]}-D)")
    scale, unit = (motor_range_mm, "mm") if motor_range_mm else (1.0, "normalised motor units")
    gantry_like = goals["commands"].shape[-1] == 2 or "looks_mm" not in goals
    points = goals["commands"] if gantry_like else goals["looks_mm"] / (motor_range_mm or 1.0)
    axes[1].plot(t, scale * mean_pairwise_distance(points), "o-", ms=3, lw=1, color="tab:red",
                 label="I(goal), clipped to the motor range" if gantry_like else
                       "where the camera would look at I(goal) (a body of "
                       f"{goals['commands'].shape[-1]} actuators)")
    axes[1].axhline(scale * UNIT_SQUARE_MEAN_DISTANCE, color="k", ls="--", lw=0.8,
                    label=f"uniform random pairs over the {'motor' if gantry_like else 'gantry camera'} square "
                          f"({scale * UNIT_SQUARE_MEAN_DISTANCE:.3g} {unit})")
    axes[1].set_ylabel(f"mean pairwise distance,\n{unit}")
    axes[1].set_xlabel("iteration (goals.npz checkpoints)")
    for axis in axes:
        axis.set_ylim(bottom=0)
        axis.grid(alpha=0.3)
        axis.legend(loc="best", fontsize=7)
    n_goals = goals["goals"].shape[1]
    axes[0].set_title(f"{title}\nspread of the {n_goals} goals: mean distance between two of them, "
                      f"at each checkpoint", fontsize=10)
    return _save(figure, path)


def _code_pair_reference(info: dict) -> float | None:
    """run.json's ``reference.code_pair_distance`` (nested or as a dotted key), if present."""
    reference = info.get("reference")
    value = reference.get("code_pair_distance") if isinstance(reference, dict) else None
    if value is None:
        value = info.get("reference.code_pair_distance")
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def caption_strips(captions: list[str], width: int, height: int = GIF_CAPTION_PX) -> np.ndarray:
    """(n, height, width) uint8: each caption in white 9-point text on black, drawn by matplotlib's Agg."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width / 100, height / 100), dpi=100, facecolor="black")
    canvas = FigureCanvasAgg(figure)
    text = figure.text(0.04, 0.5, "", color="white", fontsize=9, va="center", ha="left", family="DejaVu Sans Mono")
    strips = np.zeros((len(captions), height, width), dtype=np.uint8)
    for k, caption in enumerate(captions):
        text.set_text(caption)
        canvas.draw()
        pixels = np.asarray(canvas.buffer_rgba())[:height, :width, 0]
        strips[k, :pixels.shape[0], :pixels.shape[1]] = pixels
    return strips


def gif_captions(video: dict[str, np.ndarray], metrics: dict[str, np.ndarray] | None = None,
                 motor_range_mm: float = 750.0) -> list[str]:
    """One caption a frame of video.npz: its iteration, and where the camera looked at the end of that iteration's
    move (:func:`desk_points` × ``motor_range_mm``; on the gantry where it stood), with the heading where it turns,
    when ``metrics`` has the row."""
    rows = {int(t): k for k, t in enumerate(metrics["iteration"])} if metrics is not None else {}
    desk = desk_points(metrics, motor_range_mm) if metrics is not None else None
    turns = metrics is not None and "heading_deg" in metrics and bool(np.any(metrics["heading_deg"] != 0.0))
    captions = []
    for t in np.asarray(video["iterations"]).astype(int):
        caption = f"iteration {t}"
        if t in rows:
            x, y = desk[0][rows[t]] * motor_range_mm, desk[1][rows[t]] * motor_range_mm
            caption += f"\nx {x:4.0f} mm, y {y:4.0f} mm"
            if turns:
                caption += f", {metrics['heading_deg'][rows[t]]:4.0f}°"
        captions.append(caption)
    return captions


def write_gif(video: dict[str, np.ndarray], path: Path, captions: list[str] | None = None) -> Path:
    """camera.gif: each frame of video.npz ((n, 64, 64) grey or (n, 64, 64, 3)) enlarged :data:`GIF_SCALE`×
    (nearest) over a caption strip (:func:`gif_captions`; the iteration alone when None), every
    :data:`GIF_FRAME_SECONDS`, looping."""
    import imageio.v2 as imageio

    frames = np.repeat(np.repeat(video["frames"], GIF_SCALE, axis=1), GIF_SCALE, axis=2)
    strips = caption_strips(captions if captions is not None else gif_captions(video), frames.shape[2])
    if frames.ndim == 4:
        strips = np.repeat(strips[..., None], frames.shape[3], axis=3)
    frames = np.concatenate([frames, strips.astype(frames.dtype)], axis=1)
    # imageio's pillow writer reads ``duration`` in milliseconds: in seconds the delay rounded to 0
    imageio.mimsave(path, list(frames), duration=GIF_FRAME_SECONDS * 1000.0, loop=0)
    return path


def plot_run(folder: str | Path) -> list[Path]:
    """Every figure of the run in ``folder``; returns the paths written. A run that pursued no goal (random motor
    babbling) gets no goals.png and no thresholds.png: they show goal selection."""
    from pemj.common.config import config_from_dict

    log = RunLog(folder)
    info = log.read_info()
    metrics = log.read_metrics()
    if not len(next(iter(metrics.values()), ())):  # a run that failed or was stopped before its first row
        raise PemjError(f"{folder} has no metrics row yet ({log.state()}); there is nothing to plot")
    config = config_from_dict(log.read_config())
    monitor, motor_range_mm = config.monitor, config.sim.motor_range_mm
    out = Path(folder) / "figures"
    out.mkdir(exist_ok=True)
    name = Path(folder).resolve().name
    if name.startswith("seed"):  # a grid's <experiment>/seed<N>
        name = f"{Path(folder).resolve().parent.name}/{name}"
    title = f"{name} (seed {info.get('seed')})"
    n_goals = sum(1 for key in metrics if key.startswith("slope_goal_"))
    goal_history = log.load_arrays(GOALS_FILE)
    pursued_goals = bool(np.isfinite(metrics["goal"]).any())  # none under selection.command_rule random_motor
    written = [
        plot_mse(metrics, out / "mse.png", title, info.get("reference"), config.cae.code_size, motor_range_mm,
                 config.dataset.test_size),
        plot_dynamics(metrics, out / "dynamics.png", title, monitor, motor_range_mm),
        *([plot_goals(metrics, out / "goals.png", title, monitor, n_goals)] if pursued_goals else []),
        plot_valence(metrics, out / "valence.png", title, monitor),
        *([plot_thresholds(metrics, monitor, out / "thresholds.png", title, motor_range_mm)] if pursued_goals else []),
        plot_exploration(metrics, goal_history, out / "exploration.png", title, motor_range_mm),
    ]
    if goal_history is not None:
        written.append(plot_goal_spread(goal_history, out / "goal_spread.png", title, motor_range_mm,
                                        _code_pair_reference(info)))
    video = log.load_arrays(VIDEO_FILE)
    if video is not None:
        written.append(write_gif(video, out / "camera.gif", gif_captions(video, metrics, motor_range_mm)))
    return written
