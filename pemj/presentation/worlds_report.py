"""``pemj report --worlds``: the same experiments in two worlds, side by side (docs/worlds.md).

    pemj report --worlds gantry=results/grid lookup=results/worlds/lookup \\
        --experiments exp0 exp3 exp4 exp7 --seeds 5 --out results/worlds/report

Each ``NAME=GRID_DIR`` is a grid folder of ``pemj grid`` whose runs all ran in one world (their ``sim.world``;
a name that is a world's, ``gantry`` or ``lookup``, must be the world its runs ran in). Only finished runs of
the chosen experiments and seeds 0..N−1 are read (:func:`pemj.presentation.report.load_grid`); the others of those cells
are listed with why they are missing. OUT gets report.md, report.json and the figures; OUT must be new, empty
or a report this command wrote, and is replaced as a whole (nothing half-written is left).

What it measures, and how:

* **Samples per move and memory fill**: metrics.csv's ``samples`` (what each move offers the memory and the
  window); samples per commanded mm = Σ samples / Σ ``amplitude_mm``. The memory is full at the first
  iteration whose ``memory_size`` reaches ``memory.capacity``; it is expected where ``offer_probability`` ·
  Σ samples first reaches the capacity (each offered sample enters with that probability, pemj/learning/memory.py).
* **Path and timing of moves**: path / commanded distance = Σ ``path_mm`` / Σ ``amplitude_mm`` (the gantry's
  measured path; the look-up world's path through the rounded grid points, which zigzags). The metrics do
  not hold how long a gantry move took, so every move is replayed from its recorded command
  (:func:`pemj.experiment.replay.replay_moves`, checked move by move against the metrics) for its simulated
  duration. The look-up world has no time (AC §2.3): a move lasts its samples, one look-up each.
* **MSE**: per world and experiment, mean over seeds with a 95 % t-band, the reference levels of
  :data:`pemj.presentation.report.REFERENCE_LINES`, and final MSE / predict-the-mean (the trivial baseline).
* **World against world**: each experiment's final MSE (mean of the last :data:`pemj.presentation.report.FINAL_WINDOW`
  iterations), paired by seed over the seeds finished in both worlds (a seed fixes the initial weights, the
  goal SOM and the random streams, so both worlds start from the same models and the same first command):
  paired t-test of the second world − the first, Holm-corrected over experiments × models.
* **The paper's claims**, in each world: :func:`pemj.presentation.report.judge_claims` on the chosen experiments only
  (pairwise Welch tests Holm-corrected over their pairs), with which claims those experiments cannot judge
  in full; and experiment 0's falling MSE (paper §3) from :func:`pemj.presentation.report.change_tests`.
* **Time per run**: run.json's ``timings_s`` (loop time per part, summed over every session of the run) and
  ``wall_s_last_session``. Runs of different grids ran beside different loads; a part that does the same work
  in both worlds (evaluation: F and I on the fixed test set, every iteration) gauges that difference. A fair
  speed comparison is ``pemj bench loop`` run one world after the other (docs/worlds.md, "Speed").
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from pemj.common.errors import PemjError
from pemj.common.files import check_can_create, recover_folder_swap, staging_folder, swap_in_folder
from pemj.experiment.grid import run_folders
from pemj.presentation.report import (ALPHA, FINAL_WINDOW, INITIAL_WINDOW, MODELS, REFERENCE_LINES, Experiment,
                                      _draw_references, _fmt, _limit_y_after_start, _pyplot, _save, change_tests,
                                      claim_lines, hedges_g, judge_claims, load_grid, mean_and_halfwidth,
                                      pairwise_tests, references_of)
from pemj.presentation.statistics import claim_verdict, comparison_verdict, with_holm
from pemj.experiment.runlog import RunLog

WORLD_COLUMNS = ("samples", "memory_size", "path_mm", "amplitude_mm", "command_x", "command_y", "position_x",
                 "position_y", "settled")
"""The metrics columns a worlds report reads beside the MSEs."""
WORLD_NAMES = ("gantry", "lookup")
"""The values of ``sim.world``: a ``--worlds`` name that is one of them must be its runs' world."""
PAPER_EXPERIMENTS = tuple(f"exp{n}" for n in range(8))
"""The paper's design of experiments (paper §3, its table of experiments): exp0..exp7."""
NOT_JUDGED = (
    ({"exp2", "exp3"}, "experiment 2 performs like experiment 3, slightly better (paper §3)"),
)
"""Claims of the paper that :func:`pemj.presentation.report.judge_claims` has no test for, with the experiments they
need."""
MOVES_SHOWN = 3000
"""Moves per world drawn in the scatter plots (a fixed random choice), so that the figures stay legible."""
REPORT_MARK = "worlds"
"""The key of report.json that marks a folder as this command's output (it may be replaced)."""


@dataclass
class World:
    """One world's finished runs of the chosen experiments and seeds."""

    name: str
    folder: Path
    sim_world: str
    experiments: dict[str, Experiment]
    left_out: list[str]
    """Runs of the chosen cells that are not used, each "exp/seedN (why)"."""
    infos: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    """Per experiment, per seed (as :attr:`Experiment.seeds`): run.json."""
    configs: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    """Per experiment, per seed: the resolved config (config.yaml with legacy keys filled in)."""
    replays: dict[str, list[Any]] = field(default_factory=dict)
    """Per experiment, per seed: :class:`pemj.experiment.replay.ReplayedMoves`."""

    @property
    def runs(self) -> int:
        return sum(len(e.seeds) for e in self.experiments.values())


def parse_worlds(pairs: Sequence[str]) -> list[tuple[str, Path]]:
    """``["NAME=GRID_DIR", "NAME=GRID_DIR"]`` → [(name, folder)]; exactly two, with different names."""
    worlds = []
    for pair in pairs:
        name, sep, folder = pair.partition("=")
        if not sep or not name or not folder:
            raise PemjError(f"--worlds takes NAME=GRID_DIR, not '{pair}'; e.g. --worlds gantry=results/grid "
                            "lookup=results/worlds/lookup")
        worlds.append((name, Path(folder)))
    if len(worlds) != 2:
        raise PemjError(f"--worlds takes two NAME=GRID_DIR, not {len(worlds)}; the report sets one world beside "
                        "another")
    if worlds[0][0] == worlds[1][0]:
        raise PemjError(f"--worlds names both grids '{worlds[0][0]}'; give each world its own name")
    return worlds


def _run_cells(folder: Path, experiments: Sequence[str] | None, seeds: Sequence[int] | None) -> set[tuple[str, int]]:
    """(experiment, seed) of every run folder under ``folder`` (finished or not) within the selection."""
    cells = set()
    for run in run_folders(folder):
        digits = run.name.removeprefix("seed")
        if not digits.isdigit():
            continue
        cell = (run.parent.name, int(digits))
        if (experiments is None or cell[0] in experiments) and (seeds is None or cell[1] in seeds):
            cells.add(cell)
    return cells


def load_world(name: str, folder: Path, experiments: Sequence[str] | None,
               seeds: Sequence[int] | None) -> World:
    """The world ``name``'s finished runs in ``folder`` (module doc); raises a one-line error when its runs mix
    worlds or ran in another world than the one ``name`` says."""
    from pemj.common.config import config_from_dict, config_to_dict

    try:
        found, left_out = load_grid(folder, experiments, seeds, WORLD_COLUMNS)
    except KeyError as missing:
        raise PemjError(f"--worlds {name}={folder} holds runs without the column {missing}: a body other than the "
                        "gantry (docs/bodies.md); the worlds report compares the gantry's two worlds") from None
    infos, configs, sims = {}, {}, set()
    for experiment_name, experiment in found.items():
        infos[experiment_name] = [RunLog(run).read_info() for run in experiment.folders]
        configs[experiment_name] = [config_to_dict(config_from_dict(RunLog(run).read_config(), str(run)))
                                    for run in experiment.folders]
        sims |= {config["sim"]["world"] for config in configs[experiment_name]}
    if len(sims) > 1:
        raise PemjError(f"--worlds {name}={folder} holds runs of the {' and the '.join(sorted(sims))} worlds; "
                        "give each world its own grid folder")
    sim_world = sims.pop()
    if name in WORLD_NAMES and name != sim_world:
        raise PemjError(f"--worlds {name}={folder}: its runs ran in the {sim_world} world (sim.world); "
                        f"name it {sim_world} or pass the {name} world's grid")
    return World(name, folder, sim_world, found, left_out, infos, configs)


def check_experiments(worlds: list[World], chosen: Sequence[str] | None) -> list[str]:
    """The experiments both worlds hold (the chosen ones, in order, or every one when they agree), each with
    runs of one length in both worlds."""
    held = [set(world.experiments) for world in worlds]
    if chosen is not None:
        for world in worlds:
            lacking = [name for name in chosen if name not in world.experiments]
            if lacking:
                raise PemjError(f"--worlds {world.name}={world.folder} has no finished run of {', '.join(lacking)}; "
                                "drop it from --experiments or finish its runs")
    elif held[0] != held[1]:
        only = [f"{', '.join(sorted(held[i] - held[1 - i]))} only in {worlds[i].name}" for i in (0, 1)
                if held[i] - held[1 - i]]
        raise PemjError(f"the worlds hold different experiments ({'; '.join(only)}); pass --experiments to choose "
                        "the ones to compare")
    experiments = list(chosen) if chosen is not None else list(worlds[0].experiments)
    for name in experiments:
        lengths = [world.experiments[name].curves["forward_mse"].shape[1] for world in worlds]
        if lengths[0] != lengths[1]:
            raise PemjError(f"the {name} runs have {lengths[0]} iterations in {worlds[0].name} and {lengths[1]} in "
                            f"{worlds[1].name}; compare runs of one --iterations")
    return experiments


def missing_runs(worlds: list[World], experiments: Sequence[str], seeds: Sequence[int] | None) -> dict[str, list[str]]:
    """Per world, every chosen (experiment, seed) cell without a finished run, "exp/seedN (why)": seeds 0..N−1,
    or without ``seeds`` every seed that has a run folder in either world."""
    if seeds is None:
        cells = set().union(*(_run_cells(world.folder, experiments, None) for world in worlds))
        seeds = sorted({seed for _, seed in cells})
    missing = {}
    for world in worlds:
        why = {entry.split(" ", 1)[0]: entry for entry in world.left_out}
        rows = []
        for name in experiments:
            finished = set(world.experiments[name].seeds)
            for seed in seeds:
                if seed not in finished:
                    cell = f"{name}/seed{seed}"
                    rows.append(why.get(cell, f"{cell} (no run folder)"))
        missing[world.name] = rows
    return missing


def replay_world(world: World) -> None:
    """Replay every run's moves (:func:`pemj.experiment.replay.replay_moves`) into :attr:`World.replays`."""
    from pemj.common.config import config_from_dict
    from pemj.experiment.replay import replay_moves

    for name, experiment in world.experiments.items():
        world.replays[name] = []
        for index, config in enumerate(world.configs[name]):
            metrics = {key: experiment.curves[key][index] for key in WORLD_COLUMNS}
            world.replays[name].append(replay_moves(config_from_dict(config), metrics))


# --- per-run measures ----------------------------------------------------------------------------------

def _first_at_least(values: np.ndarray, level: float) -> float:
    """The first index at which ``values`` reaches ``level``, NaN if it never does."""
    reached = np.flatnonzero(values >= level)
    return float(reached[0]) if reached.size else float("nan")


def move_measures(world: World, name: str) -> list[dict[str, float]]:
    """Per seed of experiment ``name``: samples per move, memory fill, path and timing of moves (module doc)."""
    experiment = world.experiments[name]
    rows = []
    for index, config in enumerate(world.configs[name]):
        curve = {key: experiment.curves[key][index] for key in WORLD_COLUMNS}
        replay = world.replays[name][index]
        capacity, probability = float(config["memory"]["capacity"]), float(config["memory"]["offer_probability"])
        amplitude = float(np.sum(curve["amplitude_mm"]))
        duration = replay.duration_s[replay.matches]
        rows.append({
            "seed": experiment.seeds[index],
            "samples_per_move": float(np.mean(curve["samples"])),
            "median_samples_per_move": float(np.median(curve["samples"])),
            "samples_per_commanded_mm": float(np.sum(curve["samples"]) / amplitude) if amplitude else float("nan"),
            "memory_full_at": _first_at_least(curve["memory_size"], capacity),
            "memory_full_expected_at": _first_at_least(probability * np.cumsum(curve["samples"]), capacity),
            "memory_final": float(curve["memory_size"][-1]),
            "commanded_mm_per_move": float(np.mean(curve["amplitude_mm"])),
            "path_mm_per_move": float(np.mean(curve["path_mm"])),
            "path_per_commanded_mm": float(np.sum(curve["path_mm"]) / amplitude) if amplitude else float("nan"),
            "settled_share": float(np.mean(curve["settled"] == 1)),
            "replayed_moves": int(replay.matches.size),
            "replay_mismatches": int(np.sum(~replay.matches)),
            "duration_s_per_move": float(np.mean(duration)) if np.isfinite(duration).any() else float("nan"),
            "duration_s_p95": float(np.percentile(duration, 95)) if np.isfinite(duration).any() else float("nan"),
            "moving_s_per_run": float(np.sum(duration)) if np.isfinite(duration).any() else float("nan"),
        })
    return rows


def time_measures(world: World, name: str) -> list[dict[str, float]]:
    """Per seed of experiment ``name``: loop seconds per part (run.json ``timings_s``), their sum, and the last
    session's wall time (NaN where the run took more than one session, so that it is not the whole run)."""
    rows = []
    for info in world.infos[name]:
        parts = {part: float(value) for part, value in (info.get("timings_s") or {}).items()}
        one_session = info.get("timings_last_session_s") in (None, info.get("timings_s"))
        wall = info.get("wall_s_last_session")
        rows.append({"seed": info.get("seed"), "parts": parts, "loop_s": float(sum(parts.values())),
                     "wall_s": float(wall) if wall is not None and one_session else float("nan")})
    return rows


def _mean_ci(values: Sequence[float]) -> dict[str, float]:
    """Mean, 95 % half-width and n of the finite ``values``."""
    finite = np.asarray([value for value in values if value is not None and np.isfinite(value)], dtype=np.float64)
    if not finite.size:
        return {"mean": float("nan"), "ci95": float("nan"), "n": 0}
    mean, half = mean_and_halfwidth(finite)
    return {"mean": float(mean), "ci95": float(half), "n": int(finite.size)}


# --- statistics --------------------------------------------------------------------------------------

def world_tests(worlds: list[World], experiments: Sequence[str]) -> list[dict[str, Any]]:
    """Final MSE of the second world against the first, per experiment and model: means over every finished
    run, and the paired t-test over the seeds finished in both (difference = second − first), Holm-corrected
    over the rows with a test (module doc)."""
    from scipy import stats

    first, second = worlds
    rows = []
    for key, label in MODELS:
        for name in experiments:
            a, b = first.experiments[name], second.experiments[name]
            final_a, final_b = dict(zip(a.seeds, a.final(key))), dict(zip(b.seeds, b.final(key)))
            paired = sorted(set(final_a) & set(final_b))
            difference = np.array([final_b[seed] - final_a[seed] for seed in paired])
            mean, half = mean_and_halfwidth(difference) if difference.size else (np.nan, np.nan)
            t = p = float("nan")
            if difference.size >= 2 and np.ptp(difference) > 0:
                result = stats.ttest_rel([final_b[seed] for seed in paired], [final_a[seed] for seed in paired])
                t, p = float(result.statistic), float(result.pvalue)
            rows.append({"model": label, "key": key, "experiment": name, "n_a": len(a.seeds), "n_b": len(b.seeds),
                         "mean_a": float(np.mean(a.final(key))), "mean_b": float(np.mean(b.final(key))),
                         "n_paired": len(paired), "paired_seeds": paired, "difference": float(mean),
                         "ci95": float(half), "hedges_g": hedges_g(b.final(key), a.final(key)), "t": t, "p": p})
    return with_holm(rows)


def falling_claim(experiments: dict[str, Experiment], changes: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """The paper's "experiment 0 presents descending MSE trends for both models" (paper §3), from
    :func:`pemj.presentation.report.change_tests`, in the shape of :func:`pemj.presentation.report.judge_claims`'
    claims."""
    parts = []
    for key, _ in MODELS:
        row = next(row for row in changes[key] if row["experiment"] == "exp0")
        falls = row["change"] < 0
        significant = bool(np.isfinite(row["p_holm"]) and row["p_holm"] < ALPHA)
        verdict = comparison_verdict(falls, significant)
        parts.append({"comparison": f"exp0 final < initial ({key})",
                      "mean_a": float(experiments["exp0"].final(key).mean()),
                      "mean_b": float(experiments["exp0"].initial(key).mean()), "difference": row["change"],
                      "hedges_g": float("nan"), "p_holm": row["p_holm"], "verdict": verdict})
    return {"claim": "experiment 0 (moving goals, adaptive noise, no greedy) has falling MSE in both models",
            "details": parts, "verdict": claim_verdict(parts)}


def claims_of(world: World, experiments: Sequence[str]) -> dict[str, Any]:
    """The paper's claims judged in ``world`` on ``experiments`` only, with the tests behind them and the scope
    of each (whether these experiments can judge it in full)."""
    chosen = {name: world.experiments[name] for name in experiments}
    tests = {key: pairwise_tests(chosen, key) for key, _ in MODELS}
    changes = {key: change_tests(chosen, key) for key, _ in MODELS}
    claims = judge_claims(chosen, tests, changes["forward_mse"])
    if "exp0" in chosen:
        claims.append(falling_claim(chosen, changes))
    absent = [name for name in PAPER_EXPERIMENTS if name not in chosen]
    for claim in claims:
        over_all = "highest_final_forward" in claim or "lowest_final" in claim
        claim["scope"] = (f"among {', '.join(chosen)} only; the paper's claim is over all eight experiments, "
                          f"and {', '.join(absent)} are not in this comparison") if over_all and absent else "in full"
    not_judged = [{"claim": text, "needs": sorted(needs - set(chosen)) or sorted(needs),
                   "why": "no test in pemj.presentation.report.judge_claims" if needs <= set(chosen)
                   else f"needs {', '.join(sorted(needs - set(chosen)))}"} for needs, text in NOT_JUDGED]
    return {"claims": claims, "not_judged": not_judged, "tests": tests, "changes": changes,
            "pairs": len(tests["forward_mse"])}


# --- figures -----------------------------------------------------------------------------------------

COLOURS = ("tab:blue", "tab:orange")
"""The first and the second world's colour in every figure."""


PANELS_PER_ROW = 4
"""Panels of one experiment each, per row of a figure."""


def _panels(count: int, rows_per_experiment: int = 1) -> tuple[Any, np.ndarray]:
    """A figure with ``rows_per_experiment`` panels for each of ``count`` experiments, at most
    :data:`PANELS_PER_ROW` experiments a row; its axes as (rows_per_experiment, count) with the unused hidden."""
    plt = _pyplot()
    columns = min(PANELS_PER_ROW, count)
    bands = -(-count // columns)
    figure, axes = plt.subplots(bands * rows_per_experiment, columns, layout="constrained", squeeze=False,
                                figsize=(3.6 * columns + 1.0, 3.2 * bands * rows_per_experiment + 0.8))
    chosen = np.empty((rows_per_experiment, count), dtype=object)
    for index in range(bands * columns):
        band, column = divmod(index, columns)
        for row in range(rows_per_experiment):
            axis = axes[band * rows_per_experiment + row, column]
            if index < count:
                chosen[row, index] = axis
            else:
                axis.set_visible(False)
    return figure, chosen


def plot_mse(worlds: list[World], experiments: Sequence[str], key: str, label: str, path: Path) -> Path:
    """One panel per experiment: each world's mean MSE over seeds with its 95 % band, and the reference levels."""
    figure, axes = _panels(len(experiments))
    for axis, name in zip(axes[0], experiments):
        shown = []
        for world, colour in zip(worlds, COLOURS):
            curves = world.experiments[name].curves[key]
            mean, half = mean_and_halfwidth(curves)
            t = np.arange(mean.size)
            axis.plot(t, mean, color=colour, lw=1.0, label=f"{world.name} (n={len(curves)})")
            shown.append(mean)
            if np.all(np.isfinite(half)):
                axis.fill_between(t, mean - half, mean + half, color=colour, alpha=0.18, lw=0)
        references = references_of({f"{world.name}/{name}": world.experiments[name] for world in worlds})
        levels = _draw_references(axis, references, key)
        cut = _limit_y_after_start(axis, shown, levels)
        axis.set_title(f"{worlds[0].experiments[name].label}" + ("\n(first iterations above the axis)" if cut else ""),
                       fontsize=8)
        axis.set_xlabel("iteration", fontsize=8)
        axis.set_ylabel(f"{label} MSE on the test set", fontsize=8)
        axis.grid(alpha=0.3)
        axis.legend(fontsize=6, loc="upper right")
    figure.suptitle(f"{label} model: test-set MSE per world, mean over seeds and 95 % band (the axis fits the means; "
                    "a band of few seeds may reach beyond it), with the reference levels", fontsize=10)
    return _save(figure, path)


def plot_samples(worlds: list[World], experiments: Sequence[str], path: Path) -> Path:
    """Top: each experiment's histogram of samples per move in both worlds (every move of every run).
    Bottom: memory fill (mean over seeds) against iteration, with the fill each world's samples lead one to
    expect (dotted)."""
    figure, (top, bottom) = _panels(len(experiments), rows_per_experiment=2)
    for axis, name in zip(top, experiments):
        values = [world.experiments[name].curves["samples"].ravel() for world in worlds]
        bins = np.linspace(0, max(float(v.max()) for v in values) + 1, 60)
        for world, colour, value in zip(worlds, COLOURS, values):
            axis.hist(value, bins=bins, weights=np.full(value.size, 1 / value.size), histtype="step", color=colour,
                      lw=1.0, label=f"{world.name}: mean {value.mean():.1f}, median {np.median(value):.0f}")
        axis.set_yscale("log")
        axis.set_title(f"{name}: samples per move (every move of every run)", fontsize=8)
        axis.set_xlabel("samples in the move", fontsize=8)
        axis.set_ylabel("share of the moves", fontsize=8)
        axis.legend(fontsize=6)
    for axis, name in zip(bottom, experiments):
        end = 1
        for world, colour in zip(worlds, COLOURS):
            experiment = world.experiments[name]
            config = world.configs[name][0]["memory"]
            fill = experiment.curves["memory_size"].mean(axis=0)
            expected = np.minimum(config["offer_probability"] * np.cumsum(experiment.curves["samples"], axis=1),
                                  config["capacity"]).mean(axis=0)
            axis.plot(fill, color=colour, lw=1.0, label=f"{world.name}")
            axis.plot(expected, color=colour, lw=0.8, ls=":", label=f"{world.name}: p · Σ samples")
            reached = np.flatnonzero(fill >= config["capacity"])
            end = max(end, int(reached[0]) if reached.size else fill.size)
        axis.set_xlim(0, min(int(1.3 * end), worlds[0].experiments[name].curves["memory_size"].shape[1]))
        axis.set_title(f"{name}: memory fill (mean over seeds)", fontsize=8)
        axis.set_xlabel("iteration", fontsize=8)
        axis.set_ylabel("memory size", fontsize=8)
        axis.legend(fontsize=6)
        axis.grid(alpha=0.3)
    figure.suptitle("samples per move and memory fill, per world", fontsize=10)
    return _save(figure, path)


def _shown_moves(world: World, key: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(commanded mm, ``key``) of :data:`MOVES_SHOWN` moves of the world's runs, drawn with ``rng``."""
    amplitude = np.concatenate([e.curves["amplitude_mm"].ravel() for e in world.experiments.values()])
    if key == "duration_s":
        values = np.concatenate([np.where(r.matches, r.duration_s, np.nan) for rs in world.replays.values()
                                 for r in rs])
    else:
        values = np.concatenate([e.curves[key].ravel() for e in world.experiments.values()])
    chosen = rng.choice(amplitude.size, size=min(MOVES_SHOWN, amplitude.size), replace=False)
    return amplitude[chosen], values[chosen]


def plot_moves(worlds: list[World], path: Path) -> Path:
    """Samples and path against the commanded distance of each move, and the gantry's move durations
    (moves of every experiment, :data:`MOVES_SHOWN` a world)."""
    plt = _pyplot()
    figure, axes = plt.subplots(1, 3, figsize=(15, 4.5), layout="constrained")
    for world, colour in zip(worlds, COLOURS):
        rng = np.random.default_rng(0)
        x, samples = _shown_moves(world, "samples", rng)
        axes[0].scatter(x, samples, s=3, alpha=0.35, color=colour, lw=0, label=world.name)
        rng = np.random.default_rng(0)
        x, path_mm = _shown_moves(world, "path_mm", rng)
        axes[1].scatter(x, path_mm, s=3, alpha=0.35, color=colour, lw=0, label=world.name)
        rng = np.random.default_rng(0)
        x, duration = _shown_moves(world, "duration_s", rng)
        if np.isfinite(duration).any():
            axes[2].scatter(x, duration, s=3, alpha=0.35, color=colour, lw=0, label=world.name)
    top = max(float(np.max(e.curves["amplitude_mm"])) for world in worlds for e in world.experiments.values())
    axes[0].plot([0, top], [0, top], color="0.3", lw=0.8, ls="--", label="one sample per commanded mm")
    axes[1].plot([0, top], [0, top], color="0.3", lw=0.8, ls="--", label="path = commanded distance")
    timeless = [world.name for world in worlds if world.sim_world == "lookup"]
    axes[2].set_title("simulated duration of a move (replayed)" +
                      (f"\n{', '.join(timeless)}: no time, a move lasts its samples" if timeless else ""), fontsize=9)
    axes[0].set_title("samples of a move", fontsize=9)
    axes[1].set_title("path through the samples\n(look-up world: through the rounded grid points)", fontsize=9)
    for axis, ylabel in zip(axes, ("samples", "path, mm", "duration, s")):
        axis.set_xlabel("commanded distance |command − previous command|, mm", fontsize=8)
        axis.set_ylabel(ylabel, fontsize=8)
        axis.grid(alpha=0.3)
        if axis.collections:
            axis.legend(fontsize=7, markerscale=4)
    figure.suptitle(f"the moves of every run ({MOVES_SHOWN} drawn at random per world)", fontsize=10)
    return _save(figure, path)


def first_move_run(worlds: list[World], experiments: Sequence[str]) -> tuple[str, int] | None:
    """The (experiment, seed) finished in both worlds whose first move is the most diagonal (the largest shorter
    axis of the command, where the two worlds' paths differ most): both worlds make that move from (0, 0) to
    the same command (the same seed gives the same first command). None when no seed is finished in both."""
    best, widest = None, -1.0
    for name in experiments:
        a, b = (world.experiments[name] for world in worlds)
        for seed in sorted(set(a.seeds) & set(b.seeds)):
            index = a.seeds.index(seed)
            shorter = min(float(a.curves["command_x"][index][0]), float(a.curves["command_y"][index][0]))
            if shorter > widest:
                best, widest = (name, seed), shorter
    return best


def plot_first_move(worlds: list[World], name: str, seed: int, path: Path) -> Path:
    """One move in both worlds: the samples' positions (left), the path travelled against the gantry's simulated
    time (middle) and against the sample index (right)."""
    plt = _pyplot()
    figure, axes = plt.subplots(1, 3, figsize=(15, 4.5), layout="constrained")
    for world, colour in zip(worlds, COLOURS):
        replay = world.replays[name][world.experiments[name].seeds.index(seed)]
        positions = replay.first_positions_mm
        travelled = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(positions, axis=0), axis=1))]
        axes[0].plot(positions[:, 0], positions[:, 1], color=colour, lw=0.8, marker=".", ms=3,
                     label=f"{world.name}: {len(positions)} samples")
        if world.sim_world == "gantry":
            axes[1].plot(replay.first_times_s, travelled, color=colour, lw=1.0, marker=".", ms=2,
                         label=f"{world.name}: {replay.first_times_s[-1]:.3f} s")
        axes[2].plot(np.arange(len(travelled)), travelled, color=colour, lw=1.0, label=world.name)
    axes[0].set_aspect("equal", adjustable="datalim")
    axes[0].set_title(f"{name}/seed{seed}, iteration 0: the samples of the first move", fontsize=9)
    axes[0].set_xlabel("x, mm", fontsize=8)
    axes[0].set_ylabel("y, mm", fontsize=8)
    axes[1].set_title("path travelled against simulated time (the look-up world has none)", fontsize=9)
    axes[1].set_xlabel("time since the move began, s", fontsize=8)
    axes[2].set_title("path travelled against the sample index", fontsize=9)
    axes[2].set_xlabel("sample", fontsize=8)
    for axis in axes:
        axis.grid(alpha=0.3)
        if axis.lines:
            axis.legend(fontsize=7)
    for axis in axes[1:]:
        axis.set_ylabel("path travelled, mm", fontsize=8)
    return _save(figure, path)


def plot_time(worlds: list[World], times: dict[str, dict[str, list[dict[str, Any]]]], path: Path) -> Path:
    """Per world, the mean loop seconds per part of a run (stacked), and every run's loop time."""
    plt = _pyplot()
    figure, axes = plt.subplots(1, 2, figsize=(12, 4.5), layout="constrained")
    parts = _time_parts({"time": times})
    colours = plt.get_cmap("tab10")
    for index, world in enumerate(worlds):
        rows = [row for rows in times[world.name].values() for row in rows]
        bottom = 0.0
        for k, part in enumerate(parts):
            value = float(np.mean([row["parts"].get(part, 0.0) for row in rows]))
            axes[0].bar(index, value, bottom=bottom, color=colours(k % 10), label=part if index == 0 else None)
            bottom += value
        for k, name in enumerate(times[world.name]):
            loop = [row["loop_s"] for row in times[world.name][name]]
            axes[1].scatter(np.full(len(loop), k + (index - 0.5) * 0.2), loop, color=COLOURS[index], s=14,
                            label=world.name if k == 0 else None)
    axes[0].set_xticks(range(len(worlds)), [world.name for world in worlds])
    axes[0].set_ylabel("loop seconds per run (mean over runs)", fontsize=8)
    axes[0].set_title("where a run's time goes (run.json timings_s); the worlds ran beside different loads",
                      fontsize=9)
    axes[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    names = list(times[worlds[0].name])
    axes[1].set_xticks(range(len(names)), names)
    axes[1].set_ylabel("loop seconds of a run", fontsize=8)
    axes[1].set_title("every run's loop time", fontsize=9)
    axes[1].legend(fontsize=7)
    for axis in axes:
        axis.grid(alpha=0.3, axis="y")
    return _save(figure, path)


# --- the report --------------------------------------------------------------------------------------

def config_differences(worlds: list[World], experiments: Sequence[str]) -> list[str]:
    """"section.key: first vs second" for each resolved config key whose values differ between the worlds'
    runs of an experiment, run.seed left out (the worlds should differ in sim.world alone)."""
    differences = set()
    for name in experiments:
        values = []
        for world in worlds:
            seen: dict[str, set[str]] = {}
            for config in world.configs[name]:
                for section, keys in config.items():
                    for key, value in keys.items():
                        if f"{section}.{key}" != "run.seed":
                            seen.setdefault(f"{section}.{key}", set()).add(json.dumps(value))
            values.append(seen)
        for key in sorted(set(values[0]) | set(values[1])):
            a, b = values[0].get(key, set()), values[1].get(key, set())
            if a != b:
                first, second = (" | ".join(sorted(held)) or "(absent)" for held in (a, b))
                differences.add(f"{key}: {first} vs {second}")
    return sorted(differences)


def check_out(out: Path, worlds: list[tuple[str, Path]]) -> None:
    """OUT must be new, empty or a report this command wrote; never a grid folder (module doc)."""
    if out.exists() and not out.is_dir():
        raise PemjError(f"--out {out} is a file, not a folder; pass a new folder for the report")
    check_can_create(out, "--out")  # a file above it, a read-only parent
    for name, folder in worlds:
        if out.resolve() == folder.resolve() or folder.resolve() in out.resolve().parents:
            raise PemjError(f"--out {out} lies in the grid folder of --worlds {name}={folder}; pass a folder "
                            "outside it")
    if out.is_dir() and any(out.iterdir()):
        marked = out / "report.json"
        try:
            ours = REPORT_MARK in json.loads(marked.read_text())
        except (OSError, ValueError):
            ours = False
        if not ours:
            raise PemjError(f"--out {out} holds other files, and the report replaces the whole folder; pass a new "
                            "folder or one that 'pemj report --worlds' wrote")


def build_worlds_report(pairs: Sequence[str], out: str | Path, experiments: Sequence[str] | None = None,
                        seeds: int | None = None, progress: Callable[[str], None] | None = None) -> Path:
    """Write OUT/{report.md, report.json, *.png} for the worlds ``pairs`` ("NAME=GRID_DIR", two); returns the
    markdown path. ``experiments``: the ones to compare (default: those both worlds hold, which must be the
    same); ``seeds``: seeds 0..seeds−1 (default: every seed); ``progress``: called with a line before each
    slow step (replaying the moves, drawing)."""
    say = progress or (lambda line: None)
    named = parse_worlds(pairs)
    out = Path(out).expanduser()
    if seeds is not None and seeds < 1:
        raise PemjError(f"--seeds must be at least 1, not {seeds}")
    if experiments is not None and len(set(experiments)) != len(experiments):
        raise PemjError("--experiments names an experiment twice; name each once")
    check_out(out, named)
    chosen_seeds = list(range(seeds)) if seeds is not None else None
    worlds = [load_world(name, folder, experiments, chosen_seeds) for name, folder in named]
    experiments = check_experiments(worlds, experiments)
    missing = missing_runs(worlds, experiments, chosen_seeds)
    for world in worlds:
        world.experiments = {name: world.experiments[name] for name in experiments}
        cost = " (the gantry's physics: a few seconds a run)" if world.sim_world == "gantry" else ""
        say(f"replaying the moves of {world.runs} {world.name} runs{cost}")
        replay_world(world)
    say(f"writing the report and its figures to {out}")
    recover_folder_swap(out)
    staging = staging_folder(out)
    staging.parent.mkdir(parents=True, exist_ok=True)
    staging.mkdir()
    try:
        _write(worlds, experiments, chosen_seeds, missing, staging)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    swap_in_folder(out)
    return out / "report.md"


def _write(worlds: list[World], experiments: Sequence[str], chosen_seeds: list[int] | None,
           missing: dict[str, list[str]], staging: Path) -> None:
    """The report's files, into ``staging`` (:func:`build_worlds_report`)."""
    moves = {world.name: {name: move_measures(world, name) for name in experiments} for world in worlds}
    times = {world.name: {name: time_measures(world, name) for name in experiments} for world in worlds}
    references = {world.name: references_of(world.experiments) for world in worlds}
    comparison = world_tests(worlds, experiments)
    claims = {world.name: claims_of(world, experiments) for world in worlds}
    tables = {world.name: {key: [{"experiment": name, "n": len(e.seeds), "seeds": e.seeds,
                                  "initial": float(np.mean(e.initial(key))), **_mean_ci(e.final(key))}
                                 for name, e in world.experiments.items()] for key, _ in MODELS}
              for world in worlds}
    figures = {f"mse_{label}": plot_mse(worlds, experiments, key, label, staging / f"mse_{label}.png")
               for key, label in MODELS}
    figures["samples"] = plot_samples(worlds, experiments, staging / "samples_and_memory.png")
    figures["moves"] = plot_moves(worlds, staging / "moves.png")
    first = first_move_run(worlds, experiments)
    if first is not None:
        figures["first_move"] = plot_first_move(worlds, *first, staging / "first_move.png")
    figures["time"] = plot_time(worlds, times, staging / "time_per_run.png")
    summary = {
        REPORT_MARK: {world.name: {"folder": str(world.folder), "sim_world": world.sim_world, "runs": world.runs,
                                   "seeds": {name: e.seeds for name, e in world.experiments.items()},
                                   "missing": missing[world.name]} for world in worlds},
        "experiments": experiments, "seeds": chosen_seeds, "final_window": FINAL_WINDOW,
        "initial_window": INITIAL_WINDOW, "references": references, "final_mse": tables,
        "world_tests": comparison, "moves": moves, "time": times,
        "claims": {name: {"claims": c["claims"], "not_judged": c["not_judged"], "pairs": c["pairs"],
                          "changes": c["changes"], "tests": c["tests"]} for name, c in claims.items()},
        "config_differences": config_differences(worlds, experiments),
        "figures": sorted(path.name for path in figures.values()),
    }
    text = _markdown(worlds, experiments, chosen_seeds, summary, claims, first)
    (staging / "report.md").write_text(text)
    (staging / "report.json").write_text(json.dumps(summary, indent=2, default=_plain) + "\n")


def _plain(value: Any) -> Any:
    """JSON for numpy scalars and arrays."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON")


def _cell(rows: list[dict[str, Any]], key: str, digits: int = 4) -> str:
    """Mean ± 95 % half-width of ``key`` over ``rows`` (runs), "n/a" where none is finite."""
    stats = _mean_ci([row[key] for row in rows])
    if stats["n"] == 0:
        return "n/a"
    half = f" ± {_fmt_half(stats['ci95'])}" if np.isfinite(stats["ci95"]) else ""
    return f"{_fmt(stats['mean'], digits)}{half}"


def _fmt_half(value: float) -> str:
    """A 95 % half-width: whole units from 10 up (no exponent), else two significant digits."""
    return f"{value:.0f}" if abs(value) >= 10 else _fmt(value, 2)


def _markdown(worlds: list[World], experiments: Sequence[str], seeds: Sequence[int] | None, summary: dict[str, Any],
              claims: dict[str, dict[str, Any]], first: tuple[str, int] | None) -> str:
    first_world, second_world = worlds
    a, b = first_world.name, second_world.name
    seed_text = f"seeds 0–{seeds[-1]}" if seeds else "every seed"
    lines = [f"# Worlds report: {a} against {b}", "",
             f"Experiments {', '.join(experiments)}, {seed_text}; finished runs only "
             "(run.json status finished, every iteration in metrics.csv).", "",
             "| world | grid folder | sim.world | runs | " + " | ".join(experiments) + " |",
             "|---|---|---|---|" + "---|" * len(experiments)]
    for world in worlds:
        counts = " | ".join(f"n = {len(world.experiments[name].seeds)}" for name in experiments)
        lines.append(f"| {world.name} | {world.folder} | {world.sim_world} | {world.runs} | {counts} |")
    lines.append("")
    for world in worlds:
        gone = summary[REPORT_MARK][world.name]["missing"]
        lines.append(f"- Left out of {world.name} ({len(gone)}): " + (", ".join(gone) if gone else "none") + ".")
    differences = summary["config_differences"]
    lines += ["", "Config keys whose values differ between the two worlds' runs (run.seed aside): "
              + ("; ".join(f"`{d}`" for d in differences) if differences else "none") + ".",
              "", f"Final MSE = mean over a run's last {FINAL_WINDOW} iterations; initial = its first "
              f"{INITIAL_WINDOW}. ± is a 95 % t-interval over runs (n/a for one run). Partial cells (fewer "
              "seeds than chosen) carry less weight: read each n."]

    lines += ["", "## Samples per move and memory fill", "",
              "Samples per commanded mm = Σ samples / Σ commanded distance. The memory is full at the first "
              "iteration whose memory_size reaches memory.capacity; expected: where offer_probability · "
              "Σ samples first reaches it.", "",
              "| world | experiment | n | samples per move | median | samples per commanded mm | memory full at "
              "iteration | expected from the samples |", "|---|---|---|---|---|---|---|---|"]
    for name in experiments:
        for world in worlds:
            rows = summary["moves"][world.name][name]
            lines.append(f"| {world.name} | {name} | {len(rows)} | {_cell(rows, 'samples_per_move')} | "
                         f"{_cell(rows, 'median_samples_per_move', 3)} | "
                         f"{_cell(rows, 'samples_per_commanded_mm', 3)} | "
                         f"{_cell(rows, 'memory_full_at')} | {_cell(rows, 'memory_full_expected_at')} |")
    lines += ["", "![samples per move and memory fill](samples_and_memory.png)"]

    lines += ["", "## The path and timing of moves", "",
              "Commanded distance = |command − previous command|. Path = the length of the polyline through a "
              "move's samples: the gantry's measured carriage positions, the look-up world's rounded grid points. "
              "The gantry's move durations are not in the metrics: every move was replayed from its recorded "
              "command in a fresh world (pemj.experiment.replay) and checked against the metrics' samples, path and "
              "end "
              "position; the duration is the simulated time from the first sample to the last. The look-up world "
              "has no time: a move lasts its samples.", "",
              "| world | experiment | n | commanded mm per move | path mm per move | path / commanded | settled | "
              "replay mismatches | duration per move, s | 95th percentile, s | moving time per run, s |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name in experiments:
        for world in worlds:
            rows = summary["moves"][world.name][name]
            mismatches = sum(row["replay_mismatches"] for row in rows)
            replayed = sum(row["replayed_moves"] for row in rows)
            lines.append(f"| {world.name} | {name} | {len(rows)} | {_cell(rows, 'commanded_mm_per_move')} | "
                         f"{_cell(rows, 'path_mm_per_move')} | {_cell(rows, 'path_per_commanded_mm', 3)} | "
                         f"{_cell(rows, 'settled_share', 3)} | {mismatches} of {replayed} | "
                         f"{_cell(rows, 'duration_s_per_move', 3)} | {_cell(rows, 'duration_s_p95', 3)} | "
                         f"{_cell(rows, 'moving_s_per_run')} |")
    lines += ["", "![moves](moves.png)"]
    if first is not None:
        lines += ["", f"The most diagonal first move of a run finished in both worlds ({first[0]}/seed{first[1]}): "
                      "the same start and command in both.", "", "![first move](first_move.png)"]

    lines += ["", "## MSE curves and reference levels", ""]
    for key, label in MODELS:
        mean_key = REFERENCE_LINES[key][0][0]
        lines += [f"### {label.capitalize()} model", "",
                  f"Final {label} MSE and its ratio to predicting the mean (the trivial baseline; < 1 beats it).", "",
                  "| world | experiment | n | initial | final | 95 % CI | final / predict-the-mean |",
                  "|---|---|---|---|---|---|---|"]
        for name in experiments:
            for world in worlds:
                row = next(r for r in summary["final_mse"][world.name][key] if r["experiment"] == name)
                baseline = summary["references"][world.name].get(mean_key)
                ratio = row["mean"] / baseline if baseline else float("nan")
                lines.append(f"| {world.name} | {name} | {row['n']} | {_fmt(row['initial'])} | {_fmt(row['mean'])} | "
                             f"± {_fmt(row['ci95'], 2)} | {_fmt(ratio, 3)} |")
        for reference, reference_label, _ in REFERENCE_LINES[key]:
            values = [summary["references"][world.name].get(reference) for world in worlds]
            if any(value is not None for value in values):
                shown = " / ".join(_fmt(value) if value is not None else "n/a" for value in values)
                lines.append(f"| ref. ({a} / {b}) | {reference_label} | | | {shown} | | |")
        lines += ["", "The untrained level is each world's mean over its own seeds (a seed's untrained models are the "
                      "same in both worlds, so the two differ only where the worlds' seeds do).", "",
                  f"![{label} MSE](mse_{label}.png)", ""]

    lines += ["## Final MSE, world against world", "",
              f"Difference = {b} − {a}, paired by seed over the seeds finished in both worlds (same initial models and "
              "first command); paired t-test, Holm-corrected over the rows with a test. Means over every finished "
              "run of each world; Hedges' g over those runs.", "",
              f"| model | experiment | n {a} | n {b} | mean {a} | mean {b} | n paired | {b} − {a} | 95 % CI | "
              "Hedges' g | t | p | p (Holm) |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in summary["world_tests"]:
        lines.append(f"| {row['model']} | {row['experiment']} | {row['n_a']} | {row['n_b']} | {_fmt(row['mean_a'])} | "
                     f"{_fmt(row['mean_b'])} | {row['n_paired']} | {_fmt(row['difference'], 3)} | "
                     f"± {_fmt(row['ci95'], 2)} | {_fmt(row['hedges_g'], 2)} | {_fmt(row['t'], 3)} | "
                     f"{_fmt(row['p'], 3)} | {_fmt(row['p_holm'], 3)} |")

    lines += ["", "## The paper's claims in each world", "",
              f"Judged on {', '.join(experiments)} only: pairwise Welch tests of final MSE, Holm-corrected over "
              f"these experiments' {claims[a]['pairs']} pairs (the full grid report corrects over all its pairs), "
              "at α = 0.05, worded as in the grid report (docs/competence.md): a comparison holds, is direction only, "
              "is not shown (wrong sign, not significant) or does not hold; a claim holds, is partly shown, not "
              "shown, or does not hold."]
    by_claim: dict[str, list[str]] = {}
    for world in worlds:
        for claim in claims[world.name]["claims"]:
            by_claim.setdefault(claim["claim"], []).append(claim["verdict"])
    lines += ["", f"| claim | {a} | {b} | scope |", "|---|---|---|---|"]
    scopes = {claim["claim"]: claim["scope"] for claim in claims[a]["claims"]}
    for text, verdicts in by_claim.items():
        lines.append(f"| {text} | " + " | ".join(verdicts) + f" | {scopes.get(text, '')} |")
    for entry in claims[a]["not_judged"]:
        lines.append(f"| {entry['claim']} | not judged | not judged | {entry['why']} |")
    for world in worlds:
        lines += ["", f"### In the {world.name} world", ""]
        lines += claim_lines(claims[world.name]["claims"], world.experiments)

    lines += ["", "## Change over a run", "",
              "Final − initial MSE per run; one-sample t-test against 0, Holm-corrected over the experiments, per "
              "world and model (pemj.presentation.report.change_tests).", "",
              "| world | model | experiment | n | final − initial | 95 % CI | runs rising | t | p | p (Holm) |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for world in worlds:
        for key, label in MODELS:
            for row in claims[world.name]["changes"][key]:
                lines.append(f"| {world.name} | {label} | {row['experiment']} | {row['n']} | {_fmt(row['change'])} | "
                             f"± {_fmt(row['ci95'], 2)} | {row['rising_runs']} | {_fmt(row['t'], 3)} | "
                             f"{_fmt(row['p'], 3)} | {_fmt(row['p_holm'], 3)} |")

    lines += ["", "## Time per run", "",
              "Loop seconds = the sum of run.json's timings_s (every part of the loop, over every session of the "
              "run); wall = wall_s_last_session, for runs that took one session. The grids ran beside different "
              "loads, so these times compare the loads as much as the worlds: the evaluation part does the same "
              "work in both worlds (F and I on the fixed test set, every iteration), and its ratio gauges the "
              "load. For a fair speed comparison see `pemj bench loop` in docs/worlds.md (Speed), run one world "
              "after the other on one machine.", "",
              "| world | experiment | n | loop s | wall s | " + " | ".join(_time_parts(summary)) + " |",
              "|---|---|---|---|---|" + "---|" * len(_time_parts(summary))]
    for name in experiments:
        for world in worlds:
            rows = summary["time"][world.name][name]
            parts = " | ".join(_fmt(float(np.mean([row["parts"].get(part, np.nan) for row in rows])), 4)
                               for part in _time_parts(summary))
            lines.append(f"| {world.name} | {name} | {len(rows)} | {_cell(rows, 'loop_s')} | {_cell(rows, 'wall_s')} | "
                         f"{parts} |")
    gauge = {world.name: float(np.mean([row["parts"].get("evaluation", np.nan) for rows in
                                        summary["time"][world.name].values() for row in rows])) for world in worlds}
    if all(np.isfinite(value) and value > 0 for value in gauge.values()):
        lines += ["", f"Evaluation per run: {a} {_fmt(gauge[a], 3)} s, {b} {_fmt(gauge[b], 3)} s "
                      f"({b} / {a} = {_fmt(gauge[b] / gauge[a], 3)}): the same work in both worlds, so this ratio "
                      f"estimates how much more the {b} runs were slowed by their load than the {a} runs."]
    lines += ["", "![time per run](time_per_run.png)"]
    return "\n".join(lines) + "\n"


def _time_parts(summary: dict[str, Any]) -> list[str]:
    """The loop parts that any run's timings_s holds, in the first run's order."""
    parts: list[str] = []
    for world in summary["time"].values():
        for rows in world.values():
            for row in rows:
                parts += [part for part in row["parts"] if part not in parts]
    return parts
