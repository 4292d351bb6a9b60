"""The competence section of a grid's report: the field's measure beside the paper's MSE (docs/competence.md).

For every experiment whose runs hold ``competence.csv`` (:mod:`pemj.experiment.competence`), this reads the look-point
error
(mm on the desk, lower is better) of the inverse model's executed commands over the outcome test goals, and
compares the experiments on two budgets:

- **equal iterations**: the last point of the iteration schedule (the run's end, as the paper's MSE is read);
- **equal samples**: the largest number of samples observed that every run of every experiment reached, on the
  sample schedule (a uniform motor babbler observes about 5× more samples an iteration than a goal babbler, so
  it gets there far earlier).

At each, the statistics the field reports: the interquartile mean over seeds with stratified bootstrap 95 %
intervals and the probability of improvement P(X better than Y) with its interval, both from rliable
(Agarwal et al., NeurIPS 2021), beside Welch's t-tests with the Holm correction. The paper's claims and "exp4
beats B" for each baseline are then judged in this measure, with :data:`VERDICT_TEXT`'s wording.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pemj.common.errors import PemjError
from pemj.presentation.plots import FIGURE_DPI
from pemj.presentation.plots import _pyplot as _pyplot_
from pemj.presentation.statistics import (ALPHA, claim_verdict, comparison_verdict, iqm_intervals, mean_and_halfwidth,
                                          oriented, pairwise_tests, probability_better)

MEASURE = "look_error_mm_mean"
"""The primary competence measure: the mean over the test goals of the executed look point's error, mm."""
MEASURE_LABEL = "mean reach error (mm on the desk)"
SHARE = "reached_50mm"
"""The secondary measure: the share of goals reached within 50 mm (two desk cells)."""


@dataclass
class CompetenceRuns:
    """One experiment's competence records over its seeds.

    ``iterations`` (p,): the iteration schedule's points; ``by_iteration[column]`` (seeds, p). ``budgets`` (q,):
    the sample schedule's points that every seed reached; ``by_samples[column]`` (seeds, q). ``final_per_goal``
    (seeds, goals): each goal's look error at the last iteration point. ``goal_look_mm`` (goals, 2) and
    ``baseline_mm`` from the runs' per-goal files, when they hold them."""

    name: str
    seeds: list[int]
    iterations: np.ndarray
    by_iteration: dict[str, np.ndarray]
    budgets: np.ndarray
    by_samples: dict[str, np.ndarray]
    final_per_goal: np.ndarray | None
    goal_look_mm: np.ndarray | None = None
    baseline_mm: dict[str, float] = field(default_factory=dict)

    def at_budget(self, budget: int, column: str = MEASURE) -> np.ndarray:
        """(seeds,) values of ``column`` at the sample budget ``budget``."""
        index = int(np.flatnonzero(self.budgets == budget)[0])
        return self.by_samples[column][:, index]

    def final(self, column: str = MEASURE) -> np.ndarray:
        """(seeds,) values of ``column`` at the last iteration point."""
        return self.by_iteration[column][:, -1]


COLUMNS_READ = ("goals", MEASURE, SHARE, "code_distance_mean", "look_error_mm_median", "look_error_mm_p90",
                "heading_error_deg_mean", "samples_observed", "memory_writes", "path_mm", "motion_s")


def load_competence(experiments: dict[str, Any]) -> dict[str, CompetenceRuns]:
    """The competence records of each experiment of :func:`pemj.presentation.report.load_grid`, from the runs that hold
    them (a
    run made before the evaluation, or with it off, holds none); an experiment none of whose runs holds them is
    left out. :attr:`CompetenceRuns.seeds` says which seeds count, and the section names the runs left out."""
    from pemj.experiment.competence import PER_GOAL_FILE, read_competence

    found = {}
    for name, experiment in experiments.items():
        held = [(seed, folder, read_competence(folder)) for seed, folder in zip(experiment.seeds, experiment.folders)]
        held = [(seed, folder, table) for seed, folder, table in held if table is not None]
        if not held:
            continue
        seeds = [seed for seed, _, _ in held]
        tables = [table for _, _, table in held]
        per_iteration, per_samples, finals = [], [], []
        looks, baseline = None, {}
        for (_, folder, table) in held:
            done = table["schedule"] == "iterations"
            per_iteration.append({column: table[column][done] for column in ("iteration", *COLUMNS_READ)})
            spent = table["schedule"] == "samples"
            per_samples.append({column: table[column][spent] for column in ("budget", *COLUMNS_READ)})
            arrays_path = Path(folder) / PER_GOAL_FILE
            if arrays_path.is_file():
                with np.load(arrays_path) as arrays:
                    errors = arrays["look_error_mm"].astype(np.float64)
                    finals.append(errors[np.flatnonzero(done)[-1]])
                    if "goal_look_mm" in arrays.files:
                        looks = arrays["goal_look_mm"]
                        baseline = {"centre": float(arrays["baseline_centre_mm"]),
                                    "random": float(arrays["baseline_random_mm"])}
        points = {len(run["iteration"]) for run in per_iteration}
        if len(points) != 1:
            raise PemjError(f"the runs of {name} hold different competence schedules; report runs of one "
                            "evaluation.every and --iterations only")
        reached = min(len(run["budget"]) for run in per_samples)
        found[name] = CompetenceRuns(
            name=name, seeds=seeds, iterations=per_iteration[0]["iteration"],
            by_iteration={column: np.stack([run[column] for run in per_iteration]) for column in COLUMNS_READ},
            budgets=per_samples[0]["budget"][:reached],
            by_samples={column: np.stack([run[column][:reached] for run in per_samples]) for column in COLUMNS_READ},
            final_per_goal=np.stack(finals) if len(finals) == len(tables) else None,
            goal_look_mm=looks, baseline_mm=baseline)
    return found


def equal_samples_budget(runs: dict[str, CompetenceRuns]) -> int | None:
    """The largest sample budget every run of every experiment reached (None without a common one)."""
    budgets = [set(r.budgets.astype(int).tolist()) for r in runs.values()]
    common = set.intersection(*budgets) if budgets else set()
    return max(common) if common else None


# --- claims ------------------------------------------------------------------------------------------------

VERDICT_TEXT = (
    "How a verdict is reached in this measure. Each claim is a set of comparisons \"a beats b\": a's mean reach "
    f"error is lower (Welch's t-test, Holm-corrected over every pair of the grid at that budget, α = {ALPHA}). A "
    "comparison **holds** when a's error is lower and p(Holm) < α; it is **direction only** when a's error is "
    "lower but p(Holm) ≥ α; it is **not shown** when a's error is higher but not significantly (the data say "
    "neither that a beats b nor that b beats a); it **does not hold** when b's error is significantly lower. A "
    "claim holds when every comparison holds, does not hold when one does not, and is otherwise partly shown (some "
    "hold) or not shown (none does); its "
    "verdict says how many of its comparisons hold and names the others (the paper's MSE is judged the same way).")


class _Finals:
    """An experiment's values at one budget, with the ``final(key)`` that
    :func:`pemj.presentation.report.pairwise_tests` reads."""

    def __init__(self, values: np.ndarray) -> None:
        self.values = values

    def final(self, key: str) -> np.ndarray:
        return self.values


def judge(values: dict[str, np.ndarray], paper: set[str]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(claims, pairwise tests) in the competence measure at one budget (``values``: name → (seeds,) errors): the
    paper's three claims where their experiments are present, then "exp4 beats B" and "exp0 beats B" for every
    baseline B (an experiment not in ``paper``, the paper's exp0–exp7)."""

    def is_paper_experiment(name: str) -> bool:
        return name in paper

    tests = pairwise_tests({name: _Finals(np.asarray(v)) for name, v in values.items()}, MEASURE)
    names = list(values)

    def beats(a: str, b: str) -> dict[str, Any]:
        row = oriented(tests, a, b)
        return {"comparison": f"{a} beats {b}", "mean_a": row["mean_a"], "mean_b": row["mean_b"],
                "difference": row["difference"], "p_holm": row["p_holm"],
                "probability_better": probability_better(values[a], values[b]),
                "verdict": comparison_verdict(row["difference"] < 0,
                                              bool(np.isfinite(row["p_holm"]) and row["p_holm"] < ALPHA))}

    claims = []
    if "exp3" in names and len(names) > 1:
        parts = [beats(other, "exp3") for other in names if other != "exp3" and is_paper_experiment(other)]
        if parts:
            claims.append({"claim": "experiment 3 learns slowest", "details": parts})
    if "exp4" in names and len(names) > 1:
        parts = [beats("exp4", other) for other in names if other != "exp4" and is_paper_experiment(other)]
        if parts:
            claims.append({"claim": "experiment 4 learns best (among the paper's experiments here)",
                           "details": parts})
    if {"exp0", "exp4", "exp7"} <= set(names):
        claims.append({"claim": "experiments 0 and 4 beat experiment 7",
                       "details": [beats("exp0", "exp7"), beats("exp4", "exp7")]})
    for baseline in [name for name in names if not is_paper_experiment(name)]:
        for paper in [name for name in ("exp4", "exp0") if name in names]:
            claims.append({"claim": f"{paper} beats the baseline {baseline}", "details": [beats(paper, baseline)]})
    for claim in claims:
        claim["verdict"] = claim_verdict(claim["details"])
    return claims, tests


# --- figures -----------------------------------------------------------------------------------------------

def _save(figure: Any, path: Path) -> Path:
    """Write ``figure`` to ``path`` and close it."""
    figure.savefig(path, dpi=FIGURE_DPI)
    _pyplot_().close(figure)
    return path


def _colours(names: list[str]) -> dict[str, Any]:
    palette = _pyplot_().get_cmap("tab10")
    return {name: palette(k % 10) for k, name in enumerate(names)}


def plot_curves(runs: dict[str, CompetenceRuns], path: Path, samples_budget: int | None) -> Path:
    """Mean reach error and share reached within 50 mm, mean over seeds with 95 % t-bands, against iterations
    (top) and samples observed (bottom); the trivial policies' errors as dashed lines."""
    plt = _pyplot_()
    colours = _colours(list(runs))
    figure, axes = plt.subplots(2, 2, figsize=(12, 8.5))
    for row, (axis_name, x_label) in enumerate((("iterations", "iteration"), ("samples", "samples observed"))):
        for col, (column, label) in enumerate(((MEASURE, MEASURE_LABEL), (SHARE, "share of goals within 50 mm"))):
            axis = axes[row, col]
            for name, r in runs.items():
                x = r.iterations if axis_name == "iterations" else r.budgets
                data = r.by_iteration[column] if axis_name == "iterations" else r.by_samples[column]
                mean, half = mean_and_halfwidth(data)
                axis.plot(x, mean, color=colours[name], label=f"{name} (n={len(r.seeds)})", linewidth=1.4)
                if np.isfinite(half).any():
                    low, high = mean - half, mean + half
                    if column == SHARE:  # a share's band stops at 0 and 1
                        low, high = np.clip(low, 0.0, 1.0), np.clip(high, 0.0, 1.0)
                    axis.fill_between(x, low, high, color=colours[name], alpha=0.18, linewidth=0)
            baseline = next((r.baseline_mm for r in runs.values() if r.baseline_mm), {})
            if column == MEASURE:
                for key, text in (("centre", "constant command 0.5"), ("random", "uniform random command")):
                    if key in baseline:
                        axis.axhline(baseline[key], color="grey", linestyle="--" if key == "centre" else ":",
                                     linewidth=1, label=f"{text}: {baseline[key]:.0f} mm")
            if axis_name == "samples" and samples_budget is not None:
                axis.axvline(samples_budget, color="black", linewidth=0.8, alpha=0.6,
                             label=f"equal-samples budget {samples_budget:,}")
            axis.set_xlabel(x_label)
            axis.set_ylabel(label)
            axis.grid(alpha=0.3)
            positive = [b for r in runs.values() for b in r.budgets if b > 0]
            if axis_name == "samples" and positive:  # linear up to the first budget (0 is a point), log beyond
                axis.set_xscale("symlog", linthresh=float(min(positive)))
                axis.set_xlim(left=0)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    extra = [(h, lab) for h, lab in zip(*axes[1, 0].get_legend_handles_labels()) if lab not in labels]
    figure.legend(handles + [h for h, _ in extra], labels + [lab for _, lab in extra], loc="lower center",
                  ncol=4, fontsize=8, frameon=False)
    figure.suptitle("Competence by execution over the outcome test goals (mean over seeds, 95 % bands)")
    figure.tight_layout(rect=(0, 0.08, 1, 0.96))
    return _save(figure, path)


def plot_desk_map(runs: dict[str, CompetenceRuns], path: Path) -> Path | None:
    """One panel per experiment: each test goal at its look point on the desk, coloured by its reach error at the
    run's end (mean over seeds, mm); None when the runs do not hold the goals' look points."""
    shown = {name: r for name, r in runs.items() if r.final_per_goal is not None and r.goal_look_mm is not None}
    if not shown:
        return None
    plt = _pyplot_()
    columns = min(4, len(shown))
    rows = int(np.ceil(len(shown) / columns))
    figure, axes = plt.subplots(rows, columns, figsize=(3.6 * columns + 1.2, 3.5 * rows + 0.6), squeeze=False,
                                layout="constrained")
    high = max(float(np.percentile(r.final_per_goal.mean(axis=0), 95)) for r in shown.values())
    image = None
    for axis, (name, r) in zip(axes.flat, shown.items()):
        errors = r.final_per_goal.mean(axis=0)
        image = axis.scatter(r.goal_look_mm[:, 0], r.goal_look_mm[:, 1], c=errors, s=max(6.0, 5000.0 / len(errors)),
                             cmap="magma_r", vmin=0, vmax=high, marker="s")
        axis.set_title(f"{name}: mean {errors.mean():.0f} mm", fontsize=9)
        axis.set_aspect("equal")
        axis.set_xlabel("x, mm", fontsize=8)
        axis.set_ylabel("y, mm", fontsize=8)
        axis.tick_params(labelsize=7)
    for axis in list(axes.flat)[len(shown):]:
        axis.set_visible(False)
    figure.colorbar(image, ax=axes.ravel().tolist(), shrink=0.85, label="reach error at the end, mm (mean over seeds)")
    figure.suptitle("Where each method's reach error is large (each square: one test goal, where it looks)")
    return _save_whole(figure, path)  # equal-aspect panels leave margins that a fixed layout cannot size


MIN_IQM_FIGURE_HEIGHT_IN = 3.2
"""The least height of the IQM figure, inches: rliable sizes it by rows (``row_height`` each) and places its title and
x label at fixed offsets, which overlap the panels' titles and ticks below about three inches (four methods)."""


def plot_rliable(budgets: dict[str, dict[str, np.ndarray]], path: Path) -> Path:
    """rliable's interval-estimate figure: the IQM reach error with stratified bootstrap 95 % intervals, one panel
    per budget (equal iterations, equal samples)."""
    from rliable import plot_utils


    names = list(next(iter(budgets.values())))
    points, intervals = {}, {}
    for name in names:
        points[name], intervals[name] = [], []
    for label, values in budgets.items():
        estimates = iqm_intervals(values)
        for name in names:
            points[name].append(estimates[name]["iqm"])
            intervals[name].append(np.array([estimates[name]["low"], estimates[name]["high"]]))
    point_estimates = {name: np.array(points[name]) for name in names}
    interval_estimates = {name: np.stack(intervals[name], axis=1) for name in names}
    figure, _ = plot_utils.plot_interval_estimates(point_estimates, interval_estimates, metric_names=list(budgets),
                                                   algorithms=names, subfigure_width=4.6,
                                                   row_height=max(0.45, MIN_IQM_FIGURE_HEIGHT_IN / len(names)),
                                                   xlabel="IQM reach error over seeds, mm (lower is better)")
    figure.suptitle("rliable: interquartile mean with stratified bootstrap 95 % intervals", fontsize=11, y=1.04)
    return _save_whole(figure, path)


def _save_whole(figure: Any, path: Path) -> Path:
    """Save one of rliable's figures with everything it draws outside its axes (labels, names) inside the file."""
    figure.savefig(path, dpi=FIGURE_DPI, bbox_inches="tight")
    _pyplot_().close(figure)
    return path


def plot_improvement(pairs: dict[str, dict[str, float]], path: Path) -> Path:
    """rliable's probability-of-improvement figure, P(X better than Y) with 95 % intervals, one row per pair."""
    from rliable import plot_utils


    estimates = {pair: value["p"] for pair, value in pairs.items()}
    intervals = {pair: np.array([value["low"], value["high"]]) for pair, value in pairs.items()}
    axis = plot_utils.plot_probability_of_improvement(estimates, intervals, figsize=(5, 0.45 * len(pairs) + 1.2),
                                                      xlabel="P(X has the lower reach error than Y)")
    axis.figure.suptitle("rliable: probability of improvement at the run's end, 95 % intervals", fontsize=10,
                         y=1.0 + 0.3 / axis.figure.get_figheight())  # clear of rliable's column headers
    return _save_whole(axis.figure, path)


# --- the section -------------------------------------------------------------------------------------------

def _fmt(value: float, digits: int = 3) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{value:.{digits}g}"


def competence_section(experiments: dict[str, Any], out: Path, paper: set[str]) -> tuple[list[str], dict[str, Any]]:
    """The report's competence section (markdown lines) and its report.json part, with its figures in ``out``
    (``paper``: the experiments that are the paper's, exp0–exp7; the others are baselines); ([], {}) when no
    experiment's runs hold competence records."""
    runs = load_competence(experiments)
    if not runs:
        return [], {}
    try:
        import rliable  # noqa: F401
    except ImportError:
        return (["## Competence in the outcome space", "",
                 "The runs hold competence records, but rliable, which gives the field's statistics, is not "
                 "installed: `pip install 'pemj[stats]'` and report again.", ""], {})
    budget = equal_samples_budget(runs)
    final_iteration = int(next(iter(runs.values())).iterations[-1])
    at = {f"at iteration {final_iteration:,}": {name: r.final() for name, r in runs.items()}}
    if budget is not None and budget > 0:
        at[f"at {budget:,} samples observed"] = {name: r.at_budget(budget) for name, r in runs.items()}
    lines = ["## Competence in the outcome space (the field's measure)", "",
             f"Each run's inverse model was executed on {_goal_count(runs)} outcome test goals spread over the desk "
             "cells the body can look into (docs/competence.md): its command for each goal, the body settled there, "
             "the frame encoded. The measure is the mean distance between where the camera then looks and where the "
             "goal view looks (mm; lower is better). Budgets: equal iterations (the run's end) and equal samples "
             "observed (the largest number every run reached"
             + (f": {budget:,}" if budget is not None else ": none in common") + "). Statistics: rliable's "
             "interquartile mean (IQM) over seeds with stratified bootstrap 95 % intervals, the probability of "
             "improvement P(X better than Y) with its interval, and Welch's t-tests, Holm-corrected.", ""]
    without = {name: len(experiments[name].seeds) - len(r.seeds) for name, r in runs.items()}
    without.update({name: len(e.seeds) for name, e in experiments.items() if name not in runs})
    if any(without.values()):
        lines += ["Runs without competence records (made before the evaluation, or not rerun with it yet), left out "
                  "of this section: " + ", ".join(f"{name} {count} of {len(experiments[name].seeds)}"
                                                  for name, count in without.items() if count) + ".", ""]
    reach_note = paper_test_reach(next(iter(experiments.values())).folders[0])
    if reach_note:
        lines += [reach_note, ""]
    baseline = next((r.baseline_mm for r in runs.values() if r.baseline_mm), {})
    if baseline:
        lines += [f"Trivial policies on the same goals: the constant command 0.5 misses by "
                  f"{baseline['centre']:.0f} mm on average, a uniform random command by {baseline['random']:.0f} mm.",
                  ""]
    figures = {"curves": plot_curves(runs, out / "competence_curves.png", budget).name}
    desk = plot_desk_map(runs, out / "competence_map.png")
    if desk is not None:
        figures["map"] = desk.name
    figures["iqm"] = plot_rliable(at, out / "competence_iqm.png").name
    record: dict[str, Any] = {"equal_samples_budget": budget, "final_iteration": final_iteration, "budgets": {},
                              "baseline_mm": baseline, "figures": figures}
    for label, values in at.items():
        estimates = iqm_intervals(values)
        claims, tests = judge(values, paper)
        share_column = {name: (r.final(SHARE) if label.startswith("at iteration") else r.at_budget(budget, SHARE))
                        for name, r in runs.items()}
        iterations_used = {name: (np.full(len(r.seeds), final_iteration) if label.startswith("at iteration")
                                  else _iteration_at_budget(r, budget)) for name, r in runs.items()}
        lines += [f"### {label[0].upper()}{label[1:]}", "",
                  "| experiment | n | IQM reach error, mm | 95 % CI | mean | within 50 mm | iterations used |",
                  "|---|---|---|---|---|---|---|"]
        for name, e in sorted(estimates.items(), key=lambda item: item[1]["iqm"]):
            lines.append(f"| {name} | {e['n']} | {e['iqm']:.1f} | [{e['low']:.1f}, {e['high']:.1f}] | "
                         f"{e['mean']:.1f} | {100 * np.mean(share_column[name]):.0f} % | "
                         f"{np.mean(iterations_used[name]):,.0f} |")
        lines += ["", "| claim | verdict | comparisons: a − b (mm), p (Holm), P(a better than b) [95 % CI] |",
                  "|---|---|---|"]
        for claim in claims:
            parts = "; ".join(f"{p['comparison']}: {p['difference']:+.1f}, p {_fmt(p['p_holm'])}, "
                              f"P {p['probability_better']['p']:.2f} [{p['probability_better']['low']:.2f}, "
                              f"{p['probability_better']['high']:.2f}] ({p['verdict']})" for p in claim["details"])
            lines.append(f"| {claim['claim']} | **{claim['verdict']}** | {parts} |")
        lines.append("")
        record["budgets"][label] = {"iqm": estimates, "claims": claims, "tests": tests,
                                    "within_50mm": {name: float(np.mean(v)) for name, v in share_column.items()},
                                    "iterations_used": {name: float(np.mean(v)) for name, v in iterations_used.items()}}
    pairs = {f"{p['comparison'].split(' beats ')[0]},{p['comparison'].split(' beats ')[1]}": p["probability_better"]
             for claim in record["budgets"][next(iter(at))]["claims"] for p in claim["details"]}
    if pairs:
        figures["improvement"] = plot_improvement(pairs, out / "competence_improvement.png").name
    lines += [VERDICT_TEXT, "", f"![competence curves]({figures['curves']})", "", f"![IQM]({figures['iqm']})", ""]
    if "improvement" in figures:
        lines += [f"![probability of improvement, at the run's end]({figures['improvement']})", ""]
    if "map" in figures:
        lines += [f"![reach error on the desk]({figures['map']})", ""]
    return lines, record


def paper_test_reach(folder: Path) -> str | None:
    """A line on how many of the paper's test points lie outside what the commands reach, for the run in
    ``folder``: on a raster scan (the gantry), the test points beyond ``sim.motor_range_mm``; on a motor sample
    (the arms), none, since its test set is a sample of the commands; None where the dataset was given."""
    from pemj.common.config import config_from_dict
    from pemj.world.dataset import scan_test_points_mm
    from pemj.experiment.runlog import GANTRY_AXES, RunLog

    log = RunLog(folder)
    config = config_from_dict(log.read_config())
    if config.dataset.path or config.dataset.authors_folder:
        return None
    if tuple(log.read_info().get("motor_names") or GANTRY_AXES) != GANTRY_AXES:
        return (f"The paper's test set here is a sample of the body's commands ({config.dataset.test_size} of them): "
                "every point is within reach, and it is the motor babbler's own distribution.")
    points = scan_test_points_mm(config.dataset)
    reach = config.sim.motor_range_mm
    outside = int(np.sum(np.any(points > reach + 1e-9, axis=1)))
    edge = int(np.sum(np.any(np.abs(points - reach) <= 1e-9, axis=1) & ~np.any(points > reach + 1e-9, axis=1)))
    return (f"The paper's test set ({len(points)} points of the scan, up to {config.dataset.grid_max_mm:g} mm) has "
            f"{outside} ({100 * outside / len(points):.1f} %) beyond the commanded range (0–{reach:g} mm), which no "
            f"method can reach" + (f", and {edge} on its edge (reached only by a command of exactly 1)" if edge else "")
            + "; every outcome test goal is within it.")


def _goal_count(runs: dict[str, CompetenceRuns]) -> str:
    counts = sorted({int(r.by_iteration["goals"][0, 0]) for r in runs.values()})
    return " or ".join(f"{count:,}" for count in counts)


def _iteration_at_budget(runs: CompetenceRuns, budget: int) -> np.ndarray:
    """(seeds,) iterations each seed had run when it reached ``budget`` samples (from the iteration schedule's
    samples observed, interpolated)."""
    observed = runs.by_iteration["samples_observed"]
    return np.array([np.interp(budget, row, runs.iterations) for row in observed])

