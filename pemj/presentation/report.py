"""Aggregate a grid of runs into the paper's figures, tables, tests and a markdown report.

``pemj report GRID_DIR`` reads only the run folders (``GRID_DIR/<experiment>/seed<N>/``) and
writes ``GRID_DIR/report/``: ``report.md``, ``report.json`` and the figures.

Statistics, and why:

* Curves: mean over seeds with a 95 % confidence band, mean ± t(0.975, n−1)·s/√n.
* A run's *final* MSE is the mean over its last :data:`FINAL_WINDOW` iterations, and its
  *initial* MSE the mean over its first :data:`INITIAL_WINDOW`: single iterations are noisy.
* Pairwise comparisons: Welch's t-test on final MSE (no equal-variance assumption; with 5 seeds
  a rank test cannot reach significance after correction: the smallest two-sided
  Mann–Whitney p for 5 vs 5 is 0.008, times 28 pairs > 0.05), Holm-corrected over all pairs.
* Claims of the paper are judged at α = 0.05 after correction, comparison by comparison: "holds" (right
  direction and significant), "direction only (not significant)", "not shown (wrong sign, not significant)",
  "does not hold" (the other side significantly better); a claim that is not wholly shown says how many of its
  comparisons hold and names the others (:func:`claim_verdict`).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Collection, Sequence

import numpy as np

from pemj.common.errors import PemjError
from pemj.common.files import check_can_create, recover_folder_swap, staging_folder, swap_in_folder
from pemj.experiment.grid import run_folders
from pemj.experiment.runlog import GANTRY_AXES, MEMORY_FAR_SPACE, RunLog, desk_points
from pemj.presentation.statistics import (ALPHA, CONFIDENCE, DIRECTION_ONLY, DOES_NOT_HOLD, HOLDS, NOT_SHOWN,  # noqa: F401
                             VERDICTS, claim_verdict, comparison_verdict, hedges_g, holm, mean_and_halfwidth,
                             oriented, pairwise_tests, with_holm)

FINAL_WINDOW = 200
"""Iterations averaged for a run's final MSE (the last 4 % of a 5000-iteration run)."""
INITIAL_WINDOW = 40
"""Iterations averaged for a run's initial MSE (up to the first MSE-buffer update after 0)."""
EXPLORATION_CELLS = 10
"""Cells per axis of the grid over the commanded range [0, 1]² (normalised motor units) for the
exploration measure: 75 mm squares with the default ``sim.motor_range_mm`` of 750."""
LATE_WINDOW = 1000
"""Iterations at the end of a run over which late exploration is measured."""
MODELS = (("forward_mse", "forward"), ("inverse_mse", "inverse"))


@dataclass
class Experiment:
    """The finished runs of one experiment: curves (seeds × iterations) per model."""

    name: str
    seeds: list[int]
    curves: dict[str, np.ndarray]
    coverage: dict[str, list[float]] = field(default_factory=dict)
    """Fraction of the workspace's cells visited, per seed: "whole_run" and "late" (moves that I
    aimed, random commands left out) and "whole_run_with_random" (every move's endpoint)."""
    references: list[dict[str, float]] = field(default_factory=list)
    """Per seed: run.json's ``reference`` levels, plus ``untrained_forward``/``untrained_inverse``
    (the MSEs at iteration 0); runs from before references were recorded have only the latter."""
    summaries: list[dict[str, float]] = field(default_factory=list)
    """Per seed: :func:`run_summary` (memory coverage, σ, B and goal switching)."""
    folders: list[Path] = field(default_factory=list)
    """Per seed: the run folder, for readers that need more of a run than these fields."""
    description: str = ""
    """What the experiment is, from its runs' configs (:func:`describe_config`), e.g. "moving goals, adaptive
    σ, 3 % greedy"; seeds whose configs disagree on it give each description, joined by " | "."""

    @property
    def label(self) -> str:
        """Its name and description, for legends: "exp4: moving goals, adaptive σ, 3 % greedy"."""
        return f"{self.name}: {self.description}" if self.description else self.name

    def final(self, key: str) -> np.ndarray:
        window = min(FINAL_WINDOW, self.curves[key].shape[1])
        return self.curves[key][:, -window:].mean(axis=1)

    def initial(self, key: str) -> np.ndarray:
        window = min(INITIAL_WINDOW, self.curves[key].shape[1])
        return self.curves[key][:, :window].mean(axis=1)


def short_runs_note(experiments: dict[str, Experiment]) -> str:
    """A warning, or "": runs shorter than the initial and final windows together, whose final MSE is the mean of
    fewer iterations and overlaps their initial one (so "change over a run" measures little or nothing)."""
    shortest = min((experiment.curves["forward_mse"].shape[1] for experiment in experiments.values()), default=0)
    if shortest >= INITIAL_WINDOW + FINAL_WINDOW:
        return ""
    return (f" **These runs are short**: the shortest has {shortest} iterations, fewer than the {INITIAL_WINDOW} + "
            f"{FINAL_WINDOW} of the two windows, so its final MSE is the mean of its last "
            f"{min(FINAL_WINDOW, shortest)} and overlaps its initial one; the changes over a run and the verdicts "
            "read little from them.")


def _count(number: int, noun: str) -> str:
    """``number`` and ``noun``, plural unless it is 1 ("1 experiment", "4 experiments")."""
    return f"{number} {noun}{'' if number == 1 else 's'}"


def describe_config(config: dict[str, Any]) -> str:
    """The paper's three factors of a run's resolved config (config.yaml): goal SOM moving or fixed
    (``goals.fixed``), adaptive or fixed σ (``monitor.fixed_noise``, ``monitor.fixed_sigma``), and the share of
    greedy random commands (``run.greedy_probability``), e.g. "moving goals, adaptive σ, 3 % greedy"; a baseline's
    goal rule first, and random motor babbling as that alone (``selection``)."""
    from pemj.common.config import config_from_dict

    resolved = config_from_dict(config)
    if resolved.selection.command_rule == "random_motor":
        return "random motor babbling: every command uniform, no goal"
    goals = "fixed goals" if resolved.goals.fixed else "moving goals"
    noise = f"fixed σ = {resolved.monitor.fixed_sigma:g}" if resolved.monitor.fixed_noise else "adaptive σ"
    rule = "" if resolved.selection.goal_rule == "paper" else f"{GOAL_RULE_TEXT[resolved.selection.goal_rule]}, "
    return f"{rule}{goals}, {noise}, {100 * resolved.run.greedy_probability:g} % greedy"


GOAL_RULE_TEXT = {"random": "random goal babbling", "learning_progress": "learning-progress goals",
                  "prediction_error": "largest-error goals (curiosity)"}
"""How a report names a baseline's goal rule (``selection.goal_rule``; docs/baselines.md)."""


def _sort_key(name: str) -> tuple[int, str]:
    digits = "".join(ch for ch in name if ch.isdigit())
    return (int(digits) if digits else 10**6, name)


def load_grid(grid_dir: str | Path, experiments: Collection[str] | None = None, seeds: Collection[int] | None = None,
              columns: Sequence[str] = ()) -> tuple[dict[str, Experiment], list[str]]:
    """Finished runs by experiment, and the names of runs left out (unfinished or damaged).

    ``experiments``, ``seeds``: read only the folders ``<experiment>/seed<N>`` of these experiments and
    seeds (default: every one); the others are neither read nor listed as left out. ``columns``: metrics
    columns kept in :attr:`Experiment.curves` beside the MSEs, seeds × iterations each."""
    grid_dir = Path(grid_dir)
    if not grid_dir.is_dir():
        raise PemjError(f"{grid_dir} is not a folder; pass the --out folder of 'pemj grid'")
    chosen = set(experiments) if experiments is not None else None
    found: dict[str, Experiment] = {}
    left_out: list[str] = []
    for folder in run_folders(grid_dir):
        if chosen is not None and folder.parent.name not in chosen:
            continue
        if seeds is not None and folder.name not in {f"seed{seed}" for seed in seeds}:
            continue
        name = f"{folder.parent.name}/{folder.name}"
        log = RunLog(folder)
        try:
            info = log.read_info()
            metrics = log.read_metrics()
        except PemjError:
            left_out.append(f"{name} (damaged)")
            continue
        iterations = int(log.read_config()["run"]["iterations"])
        if info.get("status") != "finished" or metrics["iteration"].size != iterations:
            left_out.append(f"{name} ({info.get('status')}, {metrics['iteration'].size}/{iterations} iterations)")
            continue
        experiment = found.setdefault(folder.parent.name, Experiment(folder.parent.name, [], {}))
        experiment.seeds.append(int(info.get("seed", -1)))
        experiment.folders.append(folder)
        description = describe_config(log.read_config())
        if description not in experiment.description.split(" | "):
            experiment.description = " | ".join(filter(None, [experiment.description, description]))
        for key in [key for key, _ in MODELS] + list(columns):
            experiment.curves.setdefault(key, []).append(metrics[key])
        aimed = metrics["random_command"] != 1  # a run that did not record it counts every move as aimed
        if not np.isfinite(metrics["goal"]).any():  # random motor babbling pursues no goal: every move explores
            aimed = np.ones_like(aimed, dtype=bool)
        desk_x, desk_y = desk_points(metrics, float(log.read_config()["sim"]["motor_range_mm"]))
        for window, part in (("whole_run", slice(None)), ("late", slice(-LATE_WINDOW, None))):
            keep = aimed[part]
            experiment.coverage.setdefault(window, []).append(
                visited_fraction(desk_x[part][keep], desk_y[part][keep]))
        experiment.coverage.setdefault("whole_run_with_random", []).append(visited_fraction(desk_x, desk_y))
        reference = {key: float(value) for key, value in (info.get("reference") or {}).items()
                     if isinstance(value, (int, float))}
        reference.update(untrained_forward=float(metrics["forward_mse"][0]),
                         untrained_inverse=float(metrics["inverse_mse"][0]))
        experiment.references.append(reference)
        experiment.summaries.append(run_summary(metrics, log.read_config(), info))
    for experiment in found.values():
        lengths = {len(curve) for curves in experiment.curves.values() for curve in curves}
        if len(lengths) != 1:
            raise PemjError(f"runs of {experiment.name} have different lengths {sorted(lengths)}; "
                            f"report runs of one --iterations only")
        experiment.curves = {key: np.stack(curves) for key, curves in experiment.curves.items()}
    if not found:
        selection = "" if chosen is None and seeds is None else " of the chosen experiments and seeds"
        raise PemjError(f"{grid_dir} holds no finished run{selection} (expected <experiment>/seed<N>/run.json); "
                        f"run 'pemj grid' first")
    return dict(sorted(found.items(), key=lambda item: _sort_key(item[0]))), left_out


def _desk_memory_far_share(info: dict[str, Any]) -> float:
    """A run's memory coverage (its run.json) where it is a figure over the desk, else NaN: measured between look
    points (``memory_far_space``), or between commands on the gantry, where they coincide (runs from before the
    bodies name no motors and ran on the gantry); NaN when not recorded or recorded as unknown (None)."""
    value = info.get("memory_far_share")
    over_the_desk = (info.get("memory_far_space") == MEMORY_FAR_SPACE
                     or tuple(info.get("motor_names", GANTRY_AXES)) == GANTRY_AXES)
    return float(value) if value is not None and over_the_desk else float("nan")


def run_summary(metrics: dict[str, np.ndarray], config: dict[str, Any], info: dict[str, Any]) -> dict[str, float]:
    """What a run's monitor did, from its metrics rows (all shares in [0, 1]).

    ``memory_far_share``: test points farther than 50 mm from every memory sample at the end (run.json;
    NaN for runs that did not record it, and for a run on another body than the gantry that measured it between
    commands, in motor units × ``sim.motor_range_mm``, which are millimetres of the desk on the gantry only).
    At MSE updates: σ's share at its minimum, at its maximum and strictly between (NaN with fixed noise).
    ``mean_b``/``final_b``: the goal-buffer size.
    ``switches_per_1000``: goal changes per 1000 iterations. Of the finished goal visits:
    ``min_dwell_share`` lasted exactly min_dwell + 1 iterations (the slope rule never kept the goal, and
    the dwell rule ended the visit); ``slope_kept_share`` lasted longer (the slope rule kept the goal); the
    rest were cut short by a random goal.
    """
    monitor = config.get("monitor", {})
    updated = metrics["mse_updated"] == 1
    sigma = metrics["sigma"][updated] if updated.any() else metrics["sigma"]
    low, high = float(monitor.get("sigma_min", 0.01)), float(monitor.get("sigma_max", 0.15))
    goals = metrics["goal"][np.isfinite(metrics["goal"])]  # empty: random motor babbling pursues no goal
    changes = np.flatnonzero(np.diff(goals) != 0) + 1
    bounds = np.concatenate([[0], changes])
    visits = np.diff(bounds)
    dwell = int(monitor.get("min_dwell", 50))
    if config.get("selection", {}).get("goal_rule", "paper") != "paper":
        visits = np.array([])  # a baseline has no slope rule, and may choose the same goal again: no visit shares
    fixed = bool(monitor.get("fixed_noise", False))
    nan = float("nan")
    return {
        "memory_far_share": _desk_memory_far_share(info),
        "sigma_at_min": nan if fixed else float(np.mean(np.isclose(sigma, low))),
        "sigma_at_max": nan if fixed else float(np.mean(np.isclose(sigma, high))),
        "sigma_inside": nan if fixed else float(np.mean((sigma > low + 1e-12) & (sigma < high - 1e-12))),
        "mean_b": float(metrics["buffer_size"].mean()),
        "final_b": float(metrics["buffer_size"][-1]),
        "switches_per_1000": float(changes.size * 1000.0 / goals.size) if goals.size else nan,
        "min_dwell_share": float(np.mean(visits == dwell + 1)) if visits.size else nan,
        "slope_kept_share": float(np.mean(visits > dwell + 1)) if visits.size else nan,
    }


def references_of(experiments: dict[str, "Experiment"]) -> dict[str, float]:
    """Each reference level averaged over every run that has it (one world: the same in every run,
    except the untrained models, which differ by seed)."""
    keys = sorted({key for e in experiments.values() for r in e.references for key in r})
    return {key: float(np.mean([r[key] for e in experiments.values() for r in e.references if key in r]))
            for key in keys}


REFERENCE_LINES = {
    "forward_mse": (("forward_mean", "predict the mean code", "--"),
                    ("untrained_forward", "untrained F (iteration 0)", ":"),
                    ("offline_forward", "offline F, uniform memory", "-.")),
    "inverse_mse": (("inverse_mean", "predict the mean position", "--"),
                    ("untrained_inverse", "untrained I (iteration 0)", ":"),
                    ("offline_inverse", "offline I, uniform memory", "-.")),
}
"""Reference levels drawn on each MSE figure and listed under each table: (key, label, line style)."""


def change_tests(experiments: dict[str, Experiment], key: str) -> list[dict[str, Any]]:
    """Does an experiment's MSE fall or rise over a run? Final − initial MSE per run, one-sample
    t-test against 0 (a paired test of final vs initial), Holm-corrected over the experiments."""
    from scipy import stats

    rows = []
    for name, experiment in experiments.items():
        change = experiment.final(key) - experiment.initial(key)
        mean, half = mean_and_halfwidth(change)
        if len(change) < 2:
            t, p = float("nan"), float("nan")
        else:
            result = stats.ttest_1samp(change, 0.0)
            t, p = float(result.statistic), float(result.pvalue)
        rows.append({"experiment": name, "n": len(change), "change": float(mean), "ci95": float(half),
                     "rising_runs": int(np.sum(change > 0)), "t": t, "p": p})
    return with_holm(rows)


def judge_claims(experiments: dict[str, Experiment], tests: dict[str, list[dict[str, Any]]],
                 forward_changes: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The paper's three claims about forward (and inverse) MSE, each with its numbers and verdict.

    ``tests``: :func:`pairwise_tests` per MSE key; ``forward_changes``: :func:`change_tests` of the
    forward MSE.
    """
    claims = []
    names = set(experiments)

    def lower(a: str, b: str, key: str) -> dict[str, Any]:
        row = oriented(tests[key], a, b)
        better = row["difference"] < 0
        return {"comparison": f"{a} < {b} ({key})", "mean_a": row["mean_a"], "mean_b": row["mean_b"],
                "difference": row["difference"], "hedges_g": row["hedges_g"],
                "p_holm": row["p_holm"], "verdict": comparison_verdict(better, row["p_holm"] < ALPHA)}

    if {"exp3"} <= names and len(names) > 1:
        parts = [lower(other, "exp3", key) for key, _ in MODELS for other in experiments if other != "exp3"]
        finals = {name: float(e.final("forward_mse").mean()) for name, e in experiments.items()}
        slowest = max(finals, key=finals.get)
        rise = next(row for row in forward_changes if row["experiment"] == "exp3")
        claims.append({
            "claim": "experiment 3 (fixed goals, fixed noise, no greedy) learns slowest; its forward MSE may even rise",
            "details": parts,
            "highest_final_forward": slowest,
            "exp3_forward_final_minus_initial_mean": rise["change"],
            "exp3_runs_with_rising_forward_mse": rise["rising_runs"],
            "exp3_rise_p_holm": rise["p_holm"],
            "verdict": claim_verdict(parts, extreme=slowest == "exp3"),
        })
    if {"exp4"} <= names and len(names) > 1:
        parts = [lower("exp4", other, key) for key, _ in MODELS for other in experiments if other != "exp4"]
        best = {key: min(experiments, key=lambda n: experiments[n].final(key).mean()) for key, _ in MODELS}
        claims.append({
            "claim": "experiment 4 (moving goals, adaptive noise, greedy 3 %) learns best",
            "details": parts,
            "lowest_final": best,
            "verdict": claim_verdict(parts, extreme=all(b == "exp4" for b in best.values())),
        })
    if {"exp0", "exp4", "exp7"} <= names:
        parts = [lower(a, "exp7", key) for key, _ in MODELS for a in ("exp0", "exp4")]
        claims.append({
            "claim": "experiments 0 and 4 beat experiment 7 (fixed goals, fixed noise, greedy)",
            "details": parts,
            "verdict": claim_verdict(parts),
        })
    return claims


# --- figures ----------------------------------------------------------------------------------------

def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


FIGURE_DPI = 110


def _save(figure: Any, path: Path) -> Path:
    """Write ``figure`` (laid out by its constrained layout) to ``path`` and close it."""
    figure.savefig(path, dpi=FIGURE_DPI)
    _pyplot().close(figure)
    return path


def _limit_y_after_start(axis: Any, series: list[np.ndarray], levels: list[float] = ()) -> str:
    """Set the y axis from 0 to just above every series after its first :data:`INITIAL_WINDOW`
    iterations, so the first updates' spike (the inverse model starts far off) does not flatten
    the rest; ``levels`` (reference lines) are kept in view too. Returns a note for the title when that
    spike is cut off, else ""."""
    skip = INITIAL_WINDOW if min(values.size for values in series) > 2 * INITIAL_WINDOW else 0
    top = max([float(np.nanmax(values[skip:])) for values in series] + list(levels))
    peak = max(float(np.nanmax(values)) for values in series)
    if top <= 0:
        return ""
    axis.set_ylim(0.0, 1.1 * top)
    return f"; the first iterations reach {peak:.3g}, above the axis" if peak > 1.1 * top else ""


MSE_UNITS = {"forward_mse": "code units², summed over the code dimensions",
             "inverse_mse": "normalised command units² (× 750 mm)², summed over x, y"}
"""The units of each MSE, for the report's y axes (as pemj plot's mse.png gives them)."""


def _draw_references(axis: Any, references: dict[str, float], key: str) -> list[float]:
    """Horizontal lines at the reference levels of ``key``; returns the levels to keep in view (all but
    the untrained model's, which is the first iterations' spike that the y-limit cuts off)."""
    levels = []
    for name, label, style in REFERENCE_LINES.get(key, ()):
        if name in references and np.isfinite(references[name]):
            axis.axhline(references[name], color="0.25", ls=style, lw=1.0, label=f"{label}: {references[name]:.3g}")
            if not name.startswith("untrained"):
                levels.append(references[name])
    return levels


ZOOM_FACTOR = 2.0
"""The zoomed panel of the all-experiments figures fits its y-axis to the experiments whose final MSE is at
most this many times the lowest: the ones that compete for "learns best", whose curves tangle."""


def spread_1d(values: np.ndarray, gap: float) -> np.ndarray:
    """Positions as close to ``values`` (n,) as possible, in the same order, no two closer than ``gap``:
    labels too close form a group, spaced ``gap`` apart and centred on the mean of their values; groups
    that then come too close merge, until none do."""
    values = np.asarray(values, dtype=np.float64)
    order = np.argsort(values, kind="stable")
    groups = [[float(value)] for value in values[order]]

    def placed(group: list[float]) -> np.ndarray:
        return float(np.mean(group)) + gap * (np.arange(len(group)) - (len(group) - 1) / 2)

    k = 0
    while k < len(groups) - 1:
        if placed(groups[k + 1])[0] - placed(groups[k])[-1] < gap:
            groups[k:k + 2] = [groups[k] + groups[k + 1]]
            k = max(k - 1, 0)   # the wider group may now reach the one below
        else:
            k += 1
    positions = np.empty_like(values)
    positions[order] = np.concatenate([placed(group) for group in groups]) if groups else values
    return positions


def _draw_mean_and_band(axis: Any, t: np.ndarray, mean: np.ndarray, half: np.ndarray, colour: Any,
                        label: str | None) -> list[np.ndarray]:
    """A mean curve and its 95 % band; returns the series to keep in view."""
    axis.plot(t, mean, lw=1.0, color=colour, label=label)
    if not np.all(np.isfinite(half)):
        return [mean]
    axis.fill_between(t, mean - half, mean + half, color=colour, alpha=0.15, lw=0)
    return [mean, mean + half]


def plot_all_experiments(experiments: dict[str, Experiment], key: str, label: str, path: Path) -> Path:
    """Every experiment's mean curve with its 95 % band and the reference levels, the axis limited by
    :func:`_limit_y_after_start`; the legend says what each experiment is (:attr:`Experiment.label`).

    A second panel zooms on the means over the second half of the run, its y-axis fitted to the experiments whose final
    MSE is within :data:`ZOOM_FACTOR` of the lowest, each labelled at its end: where the curves tangle."""
    plt = _pyplot()
    figure, axes = plt.subplots(2, 1, figsize=(12, 9), layout="constrained")
    colours = plt.get_cmap("tab10")
    shown, curves = [], {}
    for i, (name, experiment) in enumerate(experiments.items()):
        mean, half = mean_and_halfwidth(experiment.curves[key])
        curves[name] = (mean, half, colours(i % 10))
        shown += _draw_mean_and_band(axes[0], np.arange(mean.size), mean, half, colours(i % 10),
                                     f"{experiment.label} (n={len(experiment.seeds)})")
    references = references_of(experiments)
    levels = _draw_references(axes[0], references, key)
    axes[0].set_xlabel("iteration")
    axes[0].set_ylabel(f"{label} MSE on the test set\n({MSE_UNITS[key]})", fontsize=8)
    cut = _limit_y_after_start(axes[0], shown, levels)
    axes[0].set_title(f"{label} model: test-set MSE, mean over seeds, 95 % confidence band (axis from 0{cut})",
                      fontsize=10)
    axes[0].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), title="experiment (seeds)",
                   title_fontsize=8)

    axis = axes[1]
    n = min(mean.size for mean, _, _ in curves.values())
    start = n // 2
    window = min(FINAL_WINDOW, n)
    finals = {name: float(mean[-window:].mean()) for name, (mean, _, _) in curves.items()}
    lowest = min(finals.values())
    zoomed = [name for name, final in finals.items() if final <= ZOOM_FACTOR * lowest]
    t = np.arange(start, n)
    for name, (mean, _, colour) in curves.items():
        axis.plot(t, mean[start:n], lw=1.0, color=colour)
    _draw_references(axis, references, key)
    bottom = min(float(np.nanmin(curves[name][0][start:n])) for name in zoomed)
    top = max(float(np.nanmax(curves[name][0][start:n])) for name in zoomed)
    pad = 0.08 * (top - bottom) if top > bottom else 0.05 * max(abs(top), 1e-9)
    axis.set_ylim(bottom - pad, top + pad)
    axis.set_xlim(start, n - 1 + 0.12 * (n - start))
    ends = np.array([curves[name][0][n - 1] for name in zoomed])
    for name, place, end in zip(zoomed, spread_1d(ends, 0.045 * (top - bottom + 2 * pad)), ends):
        axis.annotate(name, (n - 1, end), xytext=(n - 1 + 0.02 * (n - start), place), textcoords="data",
                      fontsize=8, va="center", color=curves[name][2],
                      arrowprops={"arrowstyle": "-", "color": curves[name][2], "lw": 0.5})
    others = [name for name in experiments if name not in zoomed]
    axis.set_title(f"zoom on iterations {start}–{n - 1}, means only: the y-axis fits the experiments ending within "
                   f"{ZOOM_FACTOR:g}× the lowest final MSE" + (f"\n({', '.join(others)} lie above)" if others else ""),
                   fontsize=10)
    axis.set_xlabel("iteration")
    axis.set_ylabel(f"{label} MSE on the test set\n({MSE_UNITS[key]})", fontsize=8)
    for axis in axes:
        axis.grid(alpha=0.3)
    return _save(figure, path)


def plot_experiment(experiment: Experiment, path: Path) -> Path:
    """Every seed's curves, their mean and 95 % band (left), and a zoom on the last :data:`FINAL_WINDOW`
    iterations, over which a run's final MSE is averaged (right); the legend sits right of the plots."""
    plt = _pyplot()
    figure, axes = plt.subplots(2, 2, figsize=(12, 6.5), sharex="col", width_ratios=(3, 1), layout="constrained")
    for row, (key, label) in enumerate(MODELS):
        curves = experiment.curves[key]
        t = np.arange(curves.shape[1])
        mean, half = mean_and_halfwidth(curves)
        references = references_of({experiment.name: experiment})
        window = min(FINAL_WINDOW, t.size)
        for column, part in ((0, slice(None)), (1, slice(t.size - window, None))):
            axis = axes[row, column]
            for seed, curve in zip(experiment.seeds, curves):
                axis.plot(t[part], curve[part], lw=0.5, alpha=0.6, label=f"seed {seed}")
            axis.plot(t[part], mean[part], color="k", lw=1.2, label="mean")
            levels = _draw_references(axis, references, key)
            if np.all(np.isfinite(half)):
                axis.fill_between(t[part], (mean - half)[part], (mean + half)[part], color="k", alpha=0.12, lw=0)
            axis.grid(alpha=0.3)
        cut = _limit_y_after_start(axes[row, 0], list(curves), levels)
        axes[row, 0].set_ylabel(f"{label} MSE on the test set\n({MSE_UNITS[key]})", fontsize=8)
        axes[row, 0].set_title(f"{label} model" + (f" (axis from 0{cut})" if cut else ""), fontsize=9)
        axes[row, 1].set_title(f"last {window} iterations (final MSE)", fontsize=9)
        axes[row, 1].set_ylim(*_fit(np.r_[curves[:, -window:].ravel(), mean[-window:]]))
    axes[0, 1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.04, 1.0))
    handles, labels = axes[1, 1].get_legend_handles_labels()   # the inverse model's own reference levels
    kept = [(h, text) for h, text in zip(handles, labels) if not text.startswith(("seed ", "mean"))]
    if kept:
        axes[1, 1].legend(*zip(*kept), fontsize=7, loc="upper left", bbox_to_anchor=(1.04, 1.0))
    figure.suptitle(f"{experiment.label}: every seed, mean and 95 % band")
    axes[1, 0].set_xlabel("iteration")
    axes[1, 1].set_xlabel("iteration")
    return _save(figure, path)


def _fit(values: np.ndarray, margin: float = 0.08) -> tuple[float, float]:
    """Y-limits around the finite ``values`` with ``margin`` of their span on each side."""
    finite = values[np.isfinite(values)]
    low, high = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    pad = margin * (high - low) if high > low else 0.05 * max(abs(high), 1e-9)
    return low - pad, high + pad


# --- the report -------------------------------------------------------------------------------------

def visited_fraction(x: np.ndarray, y: np.ndarray, cells: int = EXPLORATION_CELLS) -> float:
    """Fraction of a ``cells`` × ``cells`` grid over [0, 1]² holding at least one (x, y) position.

    ``x``, ``y``: where the camera looked, in units of ``sim.motor_range_mm``
    (:func:`pemj.experiment.runlog.desk_points`:
    the gantry's normalised carriage positions), shape (n,); positions past 1 (the travel beyond the commanded
    range) count in the last cell, those below 0 in the first, and missing (NaN) ones not at all.
    Returns a value in [0, 1].
    """
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    known = np.isfinite(x) & np.isfinite(y)
    column = np.clip((x[known] * cells).astype(np.int64), 0, cells - 1)
    row = np.clip((y[known] * cells).astype(np.int64), 0, cells - 1)
    return float(np.unique(row * cells + column).size / cells**2)


def exploration_summary(experiments: dict[str, Experiment]) -> dict[str, Any]:
    """Cells visited per experiment (mean and 95 % CI), and how exploration and final forward MSE
    go together over all runs (Spearman's rank correlation, which assumes no linear relation)."""
    from scipy import stats

    rows = []
    for name, experiment in experiments.items():
        row = {"experiment": name, "n": len(experiment.seeds)}
        for window in ("whole_run", "late", "whole_run_with_random"):
            mean, half = mean_and_halfwidth(np.asarray(experiment.coverage[window]))
            row[window] = float(mean)
            row[f"{window}_ci95"] = float(half)
        rows.append(row)
    coverage = np.concatenate([experiment.coverage["whole_run"] for experiment in experiments.values()])
    final = np.concatenate([experiment.final("forward_mse") for experiment in experiments.values()])
    summary: dict[str, Any] = {"cells": EXPLORATION_CELLS, "late_window": LATE_WINDOW, "rows": rows}
    if coverage.size >= 3 and np.ptp(coverage) > 0 and np.ptp(final) > 0:
        rho, p = stats.spearmanr(coverage, final)
        summary.update(spearman_rho=float(rho), spearman_p=float(p), runs=int(coverage.size))
    return summary


def _rank_test_note(experiments: dict[str, Any]) -> str:
    """Why not a rank test, when the grid is too small for one to reach significance after Holm."""
    sizes = sorted(len(experiment.seeds) for experiment in experiments.values())
    pairs = len(sizes) * (len(sizes) - 1) // 2
    if pairs < 1:
        return ""
    smallest_p = 2 / math.comb(sizes[0] + sizes[1], sizes[0])
    if smallest_p * pairs <= ALPHA:
        return ""
    return (f" Not a rank test: with {sizes[0]} and {sizes[1]} seeds the smallest two-sided Mann–Whitney p is "
            f"{smallest_p:.3g}, which no pair can keep below {ALPHA} after correcting over {pairs} pairs.")


def _fmt(value: float, digits: int = 4) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{value:.{digits}g}"


VERDICT_RULE = (
    "How a verdict is reached. Each claim is a set of pairwise comparisons of final MSE (Welch's t-test, "
    f"Holm-corrected over all pairs of the grid, α = {ALPHA}). A comparison **holds** when the difference has "
    "the claimed sign and p(Holm) < α; it is **direction only** when the sign is the claimed one but p(Holm) ≥ α "
    "(the data do not rule out no difference: more seeds, or a larger effect, would be needed); it is **not "
    "shown** when the sign is the other one but p(Holm) ≥ α (the data say neither that the claim holds nor that "
    "the other side is better); it **does not hold** when the other side is significantly better. A claim "
    "**holds** when every one of its comparisons holds (and, for 'learns best' or 'learns slowest', the "
    "experiment is also the one with the lowest, or highest, final MSE); it **does not hold** when any comparison "
    "does not; otherwise it is **partly shown** when some of its comparisons hold, and **not shown** when none "
    "does. Either way its verdict says how many of its comparisons hold and "
    "names the others.")
"""The rule that turns the pairwise tests into the claims' verdicts (:func:`judge_claims`), for the report."""


def headline_lines(claims: list[dict[str, Any]]) -> list[str]:
    """The report's headline: each claim's verdict, how many of its comparisons hold, and by name which hold,
    which point the claimed way but fail significance (direction only), which point the other way but not
    significantly (not shown), and which do not hold."""
    lines = ["## Headline", ""]
    for claim in claims:
        groups = {verdict: [part["comparison"] for part in claim["details"] if part["verdict"] == verdict]
                  for verdict in VERDICTS}
        held = len(groups[HOLDS])
        lines.append(f"- **{claim['claim']}: {claim['verdict'].split(' (')[0]}.** {held} of {len(claim['details'])} "
                     "comparisons hold. " + "; ".join(f"{verdict}: {', '.join(groups[verdict])}" for verdict in VERDICTS
                                                      if groups[verdict]) + ".")
    if not claims:
        lines.append("- No claim could be judged.")
    lines += ["", "*Direction only* means the difference has the claimed sign, but after the Holm correction "
              f"p ≥ {ALPHA}: these seeds do not rule out no difference. *Not shown* means the sign is the other one, "
              "but not significantly: neither side is shown better.", ""]
    return lines


def above_mean_lines(tables: dict[str, list[dict[str, Any]]], references: dict[str, float]) -> list[str]:
    """Which experiments end with a final MSE above predicting the mean (the trivial baseline), per model."""
    lines = ["## Against predicting the mean", ""]
    for key, label in MODELS:
        mean = references.get(REFERENCE_LINES[key][0][0])
        if not mean:
            continue
        above = [f"{row['experiment']} ({row['final'] / mean:.2f} ×)" for row in tables[key] if row["final"] > mean]
        below = [row["experiment"] for row in tables[key] if row["final"] <= mean]
        what = "code" if key == "forward_mse" else "position"
        lines.append(f"- {label.capitalize()} model: predicting the mean {what} gives {_fmt(mean)}. "
                     + (f"**Above it at the end**: {', '.join(above)}. " if above else "No experiment ends above it. ")
                     + (f"At or below it: {', '.join(below)}." if below else "No experiment ends at or below it."))
    return lines + [""]


def _short(verdict: str) -> str:
    """A claim's verdict without its bracket of counts (:func:`claim_verdict`)."""
    return verdict.split(" (")[0]


def beside_lines(claims: list[dict[str, Any]], beside: dict[str, Path]) -> list[str]:
    """Each claim's verdict beside the verdicts another grid's report gave it (``GRID/report/report.json``),
    claim by claim and comparison by comparison; a claim or comparison the other report lacks shows "–"."""
    others = {name: {claim["claim"]: claim for claim in read_beside(name, Path(grid))} for name, grid in beside.items()}
    names = list(others)
    lines = ["## Verdicts beside " + ", ".join(f"{name} ({beside[name]})" for name in names), "",
             "| claim or comparison | this grid | " + " | ".join(names) + " |",
             "|---|---|" + "---|" * len(names)]
    moved, moved_parts = [], []
    for claim in claims:
        theirs = [others[name].get(claim["claim"]) for name in names]
        ours = _short(claim["verdict"])
        lines.append(f"| **{claim['claim']}** | **{ours}** | "
                     + " | ".join(("–" if not other else f"**{_short(other['verdict'])}**"
                                   + (" (≠)" if _short(other["verdict"]) != ours else "")) for other in theirs)
                     + " |")
        moved += [f"{claim['claim']} ({name})" for name, other in zip(names, theirs)
                  if other and _short(other["verdict"]) != ours]
        for part in claim["details"]:
            cells = []
            for other in theirs:
                match = next((p for p in (other or {}).get("details", []) if p["comparison"] == part["comparison"]),
                             None)
                differs = bool(match) and match["verdict"] != part["verdict"]
                cells.append(f"{match['verdict']} ({_fmt(match['difference'], 3)})" + (" (≠)" if differs else "")
                             if match else "–")
            moved_parts += [f"{part['comparison']} ({name}: {match['verdict']})" for name, match in
                            zip(names, [next((p for p in (other or {}).get("details", [])
                                              if p["comparison"] == part["comparison"]), None) for other in theirs])
                            if match and match["verdict"] != part["verdict"]]
            lines.append(f"| {part['comparison']} | {part['verdict']} ({_fmt(part['difference'], 3)}) | "
                         + " | ".join(cells) + " |")
    lines += ["", "In brackets: the difference of final MSEs (first minus second); (≠): a verdict that differs from "
              "this grid's." + (f" Claims whose verdict moved: {'; '.join(moved)}." if moved
                                else " No claim's verdict moved.")
              + (f" Comparisons whose verdict moved (the other grid's verdict in brackets): {'; '.join(moved_parts)}."
                 if moved_parts else " No comparison's verdict moved."), ""]
    return lines


def _check_report_folder(out: Path) -> None:
    """A report folder given with ``--out`` must be new, empty or hold a report (its report.json with claims):
    the report replaces the whole folder."""
    if out.exists() and not out.is_dir():
        raise PemjError(f"--out {out} is a file, not a folder; pass a new folder for the report")
    check_can_create(out, "--out")  # a file above it, a read-only parent: refused before anything is drawn
    if out.is_dir() and any(out.iterdir()):
        try:
            ours = "claims" in json.loads((out / "report.json").read_text())
        except (OSError, ValueError):
            ours = False
        if not ours:
            raise PemjError(f"--out {out} holds other files, and the report replaces the whole folder; pass a new "
                            "folder or one that 'pemj report' wrote")


def read_beside(name: str, grid: Path) -> list[dict[str, Any]]:
    """The claims of the report written in ``grid`` (``GRID/report/report.json``, or ``grid/report.json`` when
    ``grid`` is a report folder), for ``--beside NAME=GRID``; one line if it is missing or unreadable."""
    path = grid / "report.json" if (grid / "report.json").is_file() else grid / "report" / "report.json"
    if not path.is_file():
        raise PemjError(f"--beside {name}={grid}: {path} does not exist; run pemj report {grid} first")
    try:
        claims = json.loads(path.read_text()).get("claims", [])
        if not all(isinstance(claim, dict) and {"claim", "verdict", "details"} <= set(claim) for claim in claims):
            raise ValueError("claims without claim, verdict and details")
    except (ValueError, AttributeError, UnicodeDecodeError) as error:
        raise PemjError(f"--beside {name}={grid}: {path} is not a pemj report ({type(error).__name__}); "
                        f"write it again with pemj report {grid}") from None
    return [rejudged(claim) for claim in claims]


def rejudged(claim: dict[str, Any]) -> dict[str, Any]:
    """A claim of a written report with its verdicts worded as this pemj words them (:data:`VERDICT_RULE`), from
    its comparisons' differences and p(Holm): a report written before "not shown" existed called a wrong-sign
    difference that is not significant "does not hold". Every comparison is "a < b" (a claimed lower)."""
    parts = []
    for part in claim["details"]:
        p_holm = part.get("p_holm")
        significant = p_holm is not None and np.isfinite(p_holm) and p_holm < ALPHA
        parts.append({**part, "verdict": comparison_verdict(part["difference"] < 0, bool(significant))}
                     if part.get("difference") is not None else dict(part))
    extreme = True
    if "lowest_final" in claim:
        extreme = all(best == "exp4" for best in claim["lowest_final"].values())
    if "highest_final_forward" in claim:
        extreme = claim["highest_final_forward"] == "exp3"
    return {**claim, "details": parts, "verdict": claim_verdict(parts, extreme)}


def is_paper_experiment(name: str) -> bool:
    """Whether an experiment (a grid's folder name) is one of the paper's eight, exp0–exp7."""
    return re.fullmatch(r"exp[0-7]", name) is not None


def load_against(grid_dir: Path, against: Path, experiments: dict[str, Experiment],
                 left_out: list[str]) -> tuple[dict[str, Experiment], list[str]]:
    """``experiments`` (a baselines grid) with :data:`AGAINST_EXPERIMENTS` of the paper's grid ``against`` beside
    them, the seeds the baselines ran only; a name in both is refused. An experiment of ``against`` that has not
    finished every one of those seeds is left out (named in the returned list: the comparison is on the same
    seeds), so a grid still under way can be judged on what it has; at least exp4 or exp0 must be complete."""
    seeds = sorted({seed for experiment in experiments.values() for seed in experiment.seeds})
    paper, _ = load_grid(against, AGAINST_EXPERIMENTS, seeds)
    clash = sorted(set(paper) & set(experiments))
    if clash:
        raise PemjError(f"{', '.join(clash)} is in both {grid_dir} and {against}; --against takes a grid of other "
                        "experiments (the paper's exp0, exp4 and exp7 are read from it)")
    command = (f"pemj grid --configs configs/exp0.yaml configs/exp4.yaml configs/exp7.yaml --seeds "
               f"{','.join(map(str, seeds))} --out {against}")
    lacking = {name: sorted(set(seeds) - set(paper[name].seeds)) if name in paper else seeds
               for name in AGAINST_EXPERIMENTS}
    complete = {name: paper[name] for name in AGAINST_EXPERIMENTS if not lacking[name]}
    if not set(complete) & {"exp4", "exp0"}:
        shown = "; ".join(f"{name} lacks seeds {lacking[name]} of the baselines' {seeds}" for name in ("exp4", "exp0"))
        raise PemjError(f"{against} has neither exp4 nor exp0 finished on every seed of the baselines ({shown}; the "
                        f"comparison is on the same seeds); finish them with {command}")
    incomplete = [f"{against.name}/{name} (lacks seeds {','.join(map(str, lacking[name]))})"
                  for name in AGAINST_EXPERIMENTS if lacking[name]]
    reference_name, reference = next(iter(complete.items()))
    world = _world_settings(reference.folders[0])
    for name, experiment in experiments.items():
        theirs = _world_settings(experiment.folders[0])
        changed = sorted(key for key in set(world) | set(theirs) if world.get(key) != theirs.get(key))
        if changed:
            shown = ", ".join(f"{key} {theirs.get(key)!r} in {name}, {world.get(key)!r} in {reference_name}"
                              for key in changed[:2])
            raise PemjError(f"{grid_dir}'s {name} ran in another world or loop than {against}'s {reference_name} "
                            f"({shown}); compare grids of one world, CAE, models, memory and run length")
    merged = dict(sorted({**experiments, **complete}.items(), key=lambda item: _sort_key(item[0])))
    return merged, left_out + incomplete  # an unfinished run of ``against`` is in an incomplete experiment


def _against_names(experiments: dict[str, Experiment]) -> str:
    """"exp4 and exp0", or the one of them a baselines report has (:func:`load_against` keeps complete ones)."""
    return " and ".join(name for name in ("exp4", "exp0") if name in experiments)


WORLD_SECTIONS = ("sim", "dataset", "cae", "models", "memory")
"""What a baseline and the paper's experiments it meets must share (the config sections a baseline leaves alone),
besides ``run.iterations`` and ``run.reference_updates``."""


def _world_settings(folder: Path) -> dict[str, Any]:
    """``{"section.key": value}`` of a run folder's resolved config over :data:`WORLD_SECTIONS`, its iterations and
    reference updates: what must agree for two runs to be compared."""
    from pemj.common.config import config_from_dict, config_to_dict

    resolved = config_to_dict(config_from_dict(RunLog(folder).read_config(), str(folder / "config.yaml")))
    settings = {f"{section}.{key}": value for section in WORLD_SECTIONS for key, value in resolved[section].items()}
    settings.update({f"run.{key}": resolved["run"][key] for key in ("iterations", "reference_updates")})
    settings.pop("cae.device", None)  # where the encoder ran, not what it computes (the codes are recorded)
    return settings


def judge_baselines(experiments: dict[str, Experiment], tests: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """The paper's conclusion against each baseline (every experiment that is not exp0–exp7): "exp4 beats B" and
    "exp0 beats B", each on final forward and inverse MSE (lower is better), with the tests' Holm-corrected p."""
    claims = []
    for baseline in [name for name in experiments if not is_paper_experiment(name)]:
        for paper in [name for name in ("exp4", "exp0") if name in experiments]:
            parts = []
            for key, _ in MODELS:
                row = oriented(tests[key], paper, baseline)
                parts.append({"comparison": f"{paper} < {baseline} ({key})", "mean_a": row["mean_a"],
                              "mean_b": row["mean_b"], "difference": row["difference"], "hedges_g": row["hedges_g"],
                              "p_holm": row["p_holm"],
                              "verdict": comparison_verdict(row["difference"] < 0, row["p_holm"] < ALPHA)})
            claims.append({"claim": f"{paper} beats the baseline {baseline}", "details": parts,
                           "verdict": claim_verdict(parts)})
    return claims


AGAINST_EXPERIMENTS = ("exp0", "exp4", "exp7")
"""The paper's experiments a baselines report sets beside the baselines (``pemj report --against``): its best
(exp4), its moving-goals, adaptive-noise, no-greedy architecture (exp0) and its own fixed-everything stand-in
for the field's methods (exp7)."""


def build_report(grid_dir: str | Path, progress: Callable[[str], None] | None = None,
                 against: str | Path | None = None, beside: dict[str, str | Path] | None = None,
                 experiments_only: Collection[str] | None = None, out: str | Path | None = None) -> Path:
    """Write GRID_DIR/report/{report.md, report.json, *.png}; returns the markdown path. ``progress(line)``
    hears each stage (reading the runs, the figures, the tests, writing).

    ``against``: GRID_DIR holds baselines (docs/baselines.md); the paper's grid ``against`` gives exp0, exp4 and
    exp7 on the same seeds, and the report judges the paper's conclusion against each baseline instead of the
    paper's claims (which ``against``'s own report judges). ``beside``: name → another grid whose report was
    written (``GRID/report/report.json``, or a report folder's ``report.json``): its verdicts go beside these, claim
    by claim (:func:`beside_lines`). ``experiments_only``: report these experiments of the grid alone (e.g. the four
    the bodies run, docs/bodies.md); the claims are then judged among them. ``out``: the report folder (default
    ``GRID_DIR/report``); it must be new, empty or a report this function wrote."""
    say = progress or (lambda line: None)
    grid_dir = Path(grid_dir)
    experiments, left_out = load_grid(grid_dir, experiments_only)  # nothing to report: refused before any line
    final_out = Path(out) if out is not None else grid_dir / "report"
    if out is not None:
        _check_report_folder(final_out)
    if against is not None:
        experiments, left_out = load_against(grid_dir, Path(against), experiments, left_out)
    for name, other in (beside or {}).items():
        read_beside(name, Path(other))  # refused in one line before anything is written
    say(f"read the finished runs of {grid_dir}{f' and {against}' if against is not None else ''}: "
        f"{_count(sum(len(e.seeds) for e in experiments.values()), 'run')} in "
        f"{_count(len(experiments), 'experiment')}"
        + (f" ({len(left_out)} left out: {', '.join(left_out)})" if left_out else "")
        + "; drawing the figures")
    short = short_runs_note(experiments)
    if short:
        say(short.strip().replace("**", ""))
    recover_folder_swap(final_out)
    out = staging_folder(final_out)
    out.parent.mkdir(parents=True, exist_ok=True)  # --out may name folders that do not exist yet
    out.mkdir()
    figures = [plot_all_experiments(experiments, key, label, out / f"mse_{label}.png") for key, label in MODELS]
    figures += [plot_experiment(e, out / f"{name}.png") for name, e in experiments.items()]
    say("testing the experiments pairwise and judging the paper's claims")
    tests = {key: pairwise_tests(experiments, key) for key, _ in MODELS}
    changes = {key: change_tests(experiments, key) for key, _ in MODELS}
    if against is None:
        claims = judge_claims(experiments, tests, changes["forward_mse"])
    else:
        claims = judge_baselines(experiments, tests)
    exploration = exploration_summary(experiments)
    tables = {}
    for key, _ in MODELS:
        rows = []
        for name, experiment in experiments.items():
            final_mean, final_half = mean_and_halfwidth(experiment.final(key))
            initial_mean, _ = mean_and_halfwidth(experiment.initial(key))
            rows.append({"experiment": name, "n": len(experiment.seeds), "initial": float(initial_mean),
                         "final": float(final_mean), "ci95": float(final_half)})
        tables[key] = sorted(rows, key=lambda row: row["final"])

    lines = [f"# pemj grid report: {grid_dir.name}", "",
             f"Runs: {sum(len(e.seeds) for e in experiments.values())} finished in "
             f"{_count(len(experiments), 'experiment')}"
             + (f"; left out: {', '.join(left_out)}" if left_out else "") + ".",
             f"Final MSE = mean over the last {FINAL_WINDOW} iterations of a run; initial = first {INITIAL_WINDOW}."
             + short,
             "Pairwise tests: Welch's t-test on final MSE, Holm-corrected over all pairs; 95 % t-intervals. "
             "Welch, because it does not assume equal variances, and the experiments' spreads differ widely "
             "(the CI columns)." + _rank_test_note(experiments), ""]
    references = references_of(experiments)
    lines += headline_lines(claims)
    if beside:
        lines += beside_lines(claims, {name: Path(grid) for name, grid in beside.items()})
    lines += above_mean_lines(tables, references)
    if against is None:
        lines += ["## The paper's claims", "", VERDICT_RULE, ""] + claim_lines(claims, experiments)
    else:
        lines += ["## The paper's conclusion against the field's baselines", "",
                  "The paper concludes that its architecture \"outperforms intrinsic motivation approaches where "
                  "exploratory noise and goals are fixed and a greedy strategy is applied\". Here each baseline of "
                  f"{grid_dir} (docs/baselines.md) meets {_against_names(experiments)} of {against} on the same "
                  "seeds, in the same world and loop (checked)" + ("; exp7 stands beside them in the tables as the "
                  "paper's own stand-in" if "exp7" in experiments else "") + ". The "
                  "Holm correction runs over every pair of the experiments here, more than the judged comparisons "
                  f"(it is conservative). The paper's own claims are judged in {Path(against) / 'report'}.", "",
                  VERDICT_RULE, ""]
        lines += claim_lines(claims, experiments, empty="No baseline in the grid: nothing to judge.")
    for key, label in MODELS:
        mean_key = REFERENCE_LINES[key][0][0]
        baseline = references.get(mean_key)
        lines += ["", f"## Final {label} MSE, ranked", "",
                  "| rank | experiment | n | initial | final | 95 % CI | final / predict-the-mean |",
                  "|---|---|---|---|---|---|---|"]
        for rank, row in enumerate(tables[key], 1):
            ratio = row["final"] / baseline if baseline else float("nan")
            lines.append(f"| {rank} | {row['experiment']} | {row['n']} | {_fmt(row['initial'])} | "
                         f"{_fmt(row['final'])} | ± {_fmt(row['ci95'], 2)} | {_fmt(ratio, 3)} |")
        for name, reference_label, _ in REFERENCE_LINES[key]:
            if name in references:
                lines.append(f"| ref. | {reference_label} | | | {_fmt(references[name])} | | "
                             f"{_fmt(references[name] / baseline if baseline else float('nan'), 3)} |")
        lines += ["", f"![{label} MSE](mse_{label}.png)"]
    lines += _summary_lines(experiments)
    from pemj.presentation.competence_report import competence_section

    say("the competence in the outcome space, where the runs measured it")
    competence_lines, competence = competence_section(experiments, out,
                                                      {name for name in experiments if is_paper_experiment(name)})
    if competence_lines:
        lines += [""] + competence_lines
    for key, label in MODELS:
        lines += ["", f"## Change over a run, {label} MSE", "",
                  "Final − initial MSE per run; one-sample t-test against 0, Holm-corrected over the experiments.",
                  "", "| experiment | n | final − initial | 95 % CI | runs rising | t | p | p (Holm) |",
                  "|---|---|---|---|---|---|---|---|"]
        for row in changes[key]:
            lines.append(f"| {row['experiment']} | {row['n']} | {_fmt(row['change'])} | ± {_fmt(row['ci95'], 2)} | "
                         f"{row['rising_runs']} | {_fmt(row['t'], 3)} | {_fmt(row['p'], 3)} | "
                         f"{_fmt(row['p_holm'], 3)} |")
    for key, label in MODELS:
        lines += ["", f"## Pairwise tests, final {label} MSE", "",
                  "| a | b | mean a − mean b | Hedges' g | t | p | p (Holm) |", "|---|---|---|---|---|---|---|"]
        for row in tests[key]:
            lines.append(f"| {row['a']} | {row['b']} | {_fmt(row['difference'])} | {_fmt(row['hedges_g'], 2)} | "
                         f"{_fmt(row['t'], 3)} | "
                         f"{_fmt(row['p'], 3)} | {_fmt(row['p_holm'], 3)} |")
    lines += _exploration_lines(exploration)
    lines += ["", "## Per experiment", ""] + [f"![{name}]({name}.png)" for name in experiments]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    (out / "report.json").write_text(json.dumps({"tables": tables, "tests": tests, "claims": claims,
                                                 "changes": changes, "exploration": exploration, "left_out": left_out,
                                                 "references": references,
                                                 "summaries": {name: e.summaries for name, e in experiments.items()},
                                                 "final_window": FINAL_WINDOW, "competence": competence,
                                                 "initial_window": INITIAL_WINDOW}, indent=2) + "\n")
    say(f"writing {final_out}")
    swap_in_folder(final_out)
    return final_out / "report.md"


def verdict_summary(report_dir: str | Path) -> list[str]:
    """One line per claim of a written report (its report.json): the verdict, and how many of its comparisons
    hold, are direction only, or do not hold."""
    claims = json.loads((Path(report_dir) / "report.json").read_text()).get("claims", [])
    lines = []
    for claim in claims:
        counts = {verdict: 0 for verdict in VERDICTS}
        for part in claim["details"]:
            counts[part["verdict"]] = counts.get(part["verdict"], 0) + 1
        verdict = claim["verdict"].split(" (")[0]
        lines.append(f"{claim['claim']}: {verdict} ({counts[HOLDS]} of {len(claim['details'])} "
                     f"comparisons hold, {counts[DIRECTION_ONLY]} direction only, {counts[NOT_SHOWN]} not shown, "
                     f"{counts[DOES_NOT_HOLD]} do not)")
    return lines or ["no claim could be judged (the grid lacks exp0, exp3, exp4 or exp7)"]


def claim_lines(claims: list[dict[str, Any]], experiments: dict[str, Experiment],
                empty: str = "No claim can be judged: the grid lacks exp0/exp3/exp4/exp7.") -> list[str]:
    """The markdown list of :func:`judge_claims`' ``claims``: each verdict, its numbers and its comparisons."""
    lines = []
    for claim in claims:
        lines.append(f"- **{claim['claim']}**: {claim['verdict']}.")
        if "highest_final_forward" in claim:
            lines.append(f"  Highest final forward MSE: {claim['highest_final_forward']}; exp3 final − initial "
                         f"forward MSE {_fmt(claim['exp3_forward_final_minus_initial_mean'])} "
                         f"({claim['exp3_runs_with_rising_forward_mse']} of {len(experiments['exp3'].seeds)} "
                         "runs rise; "
                         f"p(Holm) of the rise {_fmt(claim['exp3_rise_p_holm'], 3)}, see 'Change over a run').")
        if "lowest_final" in claim:
            lines.append(f"  Lowest final MSE: forward {claim['lowest_final']['forward_mse']}, "
                         f"inverse {claim['lowest_final']['inverse_mse']}.")
        for part in claim["details"]:
            lines.append(f"  - {part['comparison']}: {_fmt(part['mean_a'])} vs {_fmt(part['mean_b'])} "
                         f"(difference {_fmt(part['difference'], 3)}, Hedges' g {_fmt(part['hedges_g'], 2)}), "
                         f"p(Holm) {_fmt(part['p_holm'], 3)}: {part['verdict']}")
    if not claims:
        lines.append(empty)
    return lines


SUMMARY_COLUMNS = (
    ("memory_far_share", "test points > 50 mm from memory"), ("sigma_at_min", "σ at min"),
    ("sigma_inside", "σ between"), ("sigma_at_max", "σ at max"), ("mean_b", "mean B"), ("final_b", "final B"),
    ("switches_per_1000", "goal switches / 1000 it"), ("min_dwell_share", "visits of exactly min dwell"),
    ("slope_kept_share", "visits kept longer by the slope rule"),
)
"""The per-run summary columns of the report (:func:`run_summary`): key and heading."""


def _summary_lines(experiments: dict[str, Experiment]) -> list[str]:
    """Mean over seeds of each :func:`run_summary` column, one row per experiment."""
    lines = ["", "## Memory, noise, buffer size and goal switching", "",
             "Means over seeds. Memory coverage at the end of the run (NaN: the run did not record it, or ran on "
             "another body than the gantry with a loop that measured it in motor units, not over the desk; the "
             "Exploration section gives where the camera looked); "
             "σ shares at MSE-buffer updates (n/a: fixed noise); B over all iterations; a goal visit of exactly "
             "min_dwell + 1 iterations was ended by the dwell rule without the slope rule ever keeping it, a longer "
             "one was kept by the slope rule, the rest were cut short by a random goal.", "",
             "| experiment | n | " + " | ".join(heading for _, heading in SUMMARY_COLUMNS) + " |",
             "|---|---|" + "---|" * len(SUMMARY_COLUMNS)]
    for name, experiment in experiments.items():
        cells = []
        for key, _ in SUMMARY_COLUMNS:
            values = np.array([summary[key] for summary in experiment.summaries], dtype=np.float64)
            value = float(np.nanmean(values)) if np.isfinite(values).any() else float("nan")
            share = key not in ("mean_b", "final_b", "switches_per_1000")
            cells.append(f"{value:.0%}" if share and np.isfinite(value) else _fmt(value, 3))
        lines.append(f"| {name} | {len(experiment.seeds)} | " + " | ".join(cells) + " |")
    return lines


def _exploration_lines(exploration: dict[str, Any]) -> list[str]:
    cells = exploration["cells"]
    lines = ["", "## Exploration", "",
             f"Share of the {cells} × {cells} cells of the desk square [0, 1]² (where the camera looked at the end "
             "of a move, in units of sim.motor_range_mm: on the gantry, the commanded range) that a move ended in, "
             f"over the whole run and over its last {exploration['late_window']} iterations, "
             "counting only the moves that I aimed at a goal (random commands left out; a run that pursues no "
             "goal, random motor babbling, counts every move); the last column counts every move's endpoint, random "
             "commands included.",
             "",
             "| experiment | n | whole run | 95 % CI | last iterations | 95 % CI | whole run, with random commands |",
             "|---|---|---|---|---|---|---|"]
    for row in sorted(exploration["rows"], key=lambda row: -row["whole_run"]):
        lines.append(f"| {row['experiment']} | {row['n']} | {row['whole_run']:.0%} | ± {row['whole_run_ci95']:.0%} | "
                     f"{row['late']:.0%} | ± {row['late_ci95']:.0%} | {row['whole_run_with_random']:.0%} |")
    if "spearman_rho" in exploration:
        lines += ["", f"Over all {exploration['runs']} runs, whole-run exploration and final forward MSE have "
                      f"Spearman's ρ = {exploration['spearman_rho']:.2f} (p = {_fmt(exploration['spearman_p'], 3)})."]
    return lines
