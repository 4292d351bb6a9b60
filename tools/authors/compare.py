"""The authors' program beside pemj's look-up world: does pemj reproduce the original within seed noise? (issue 37)

    python tools/authors/compare.py --theirs runs/authors --pemj runs/authors-pemj --out results/authors

Runs in pemj's venv. ``--theirs`` is the harness's work folder (``exp<E>/run_<R>/`` with their ``results/*.npy``,
the harness's ``observed.csv`` and ``harness.json``); ``--pemj`` a grid of ``configs/exp4.yaml`` and
``configs/exp7.yaml`` with ``--with configs/authors.yaml``. Every finished run of each side is read, and both
are cut to the shortest run's length, so the comparison is at equal iterations (``--iterations`` shorter still).

Writes into ``--out``: ``comparison.json`` (per experiment and measure: each side's runs, means, spreads, Welch's
t-test, the Mann-Whitney U test, Hedges' g, and the difference against the seed spread), ``comparison.md`` (the
same as tables) and the figures ``mse.png`` (forward and inverse MSE, mean and 95 % band of each side, with
predict-the-mean) and ``dynamics.png`` (σ, the goal buffers' size, memory fill, samples per iteration, goal
switches).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

EXPERIMENTS = (4, 7)
"""The paper's experiments compared (issue 37): exp4 (moving goals, adaptive noise, 3 % random commands) and exp7
(fixed goals, fixed noise, 3 %)."""

FINAL_FRACTION = 0.1
"""The final value of a curve: the mean over its last 10 % of iterations (pemj's reports take the last 200 of
5000, 4 %; a short comparison needs a few more points against the noise of one iteration)."""

MSE_UPDATE_PERIOD = 40
"""Both programs update the MSE buffer, σ and the goal buffers' size every 40 iterations (AC §6.3)."""


def their_runs(work: Path, experiment: int) -> list[dict[str, np.ndarray]]:
    """Each finished run of theirs (one with ``harness.json``): per-iteration forward and inverse MSE, the σ and
    buffer-size histories (one entry per update), the goals selected, and the harness's observation."""
    runs = []
    for folder in sorted((work / f"exp{experiment}").glob("run_*"), key=lambda p: int(p.name.split("_")[1])):
        if not (folder / "harness.json").is_file():
            continue
        results = folder / "results"
        observed = np.genfromtxt(folder / "observed.csv", delimiter=",", names=True)
        runs.append({"name": folder.name, "forward_mse": np.load(results / "mse_fwd.npy").astype(float).ravel(),
                     "inverse_mse": np.load(results / "mse_inv.npy").astype(float).ravel(),
                     "sigma": np.load(results / "im_std_dev_exploration_noise.npy").astype(float).ravel(),
                     "buffer_size": np.load(results / "im_history_buffer_pe_max_size.npy").astype(float).ravel(),
                     "goals": np.load(results / "im_history_selected_goals.npy").astype(int).ravel(),
                     "samples": observed["samples"], "memory": observed["memory_fwd"],
                     "random": observed["random_command"],
                     "harness": json.loads((folder / "harness.json").read_text())})
    return runs


def pemj_runs(grid: Path, experiment: int) -> list[dict[str, np.ndarray]]:
    """Each finished run of pemj's grid for the experiment, in the same shapes as :func:`their_runs`."""
    from pemj.api import load_metrics
    from pemj.experiment.runlog import RunLog

    runs = []
    seeds = [p for p in (grid / f"exp{experiment}").glob("seed*") if p.is_dir() and p.name[4:].isdigit()]
    for folder in sorted(seeds, key=lambda p: int(p.name[4:])):
        if RunLog(folder).phase() != "finished":
            continue
        m = load_metrics(folder, as_frame=False)
        updated = m["mse_updated"].astype(bool)
        not_random = ~m["random_command"].astype(bool)
        runs.append({"name": folder.name, "forward_mse": m["forward_mse"], "inverse_mse": m["inverse_mse"],
                     "sigma": m["sigma"][updated], "buffer_size": m["buffer_size"][updated],
                     "goals": m["goal"][not_random].astype(int),
                     "samples": np.concatenate([[0], np.cumsum(m["samples"])]),
                     "memory": np.concatenate([[0], m["memory_size"]]), "random": m["random_command"],
                     "reference": json.loads((folder / "run.json").read_text()).get("reference", {})})
    return runs


def switches(goals: np.ndarray) -> int:
    """Goal changes between consecutive goal-directed iterations."""
    return int(np.count_nonzero(np.diff(goals))) if len(goals) > 1 else 0


def two_sample(x: np.ndarray, y: np.ndarray) -> dict[str, float]:
    """Theirs (x) against pemj (y): means, sds, Welch's t-test, Mann-Whitney U, Hedges' g, and the difference of
    means in units of the pooled seed sd with its 95 % Welch interval."""
    from scipy import stats

    from pemj.presentation.statistics import hedges_g

    out = {"n_theirs": len(x), "n_pemj": len(y), "mean_theirs": float(np.mean(x)), "mean_pemj": float(np.mean(y)),
           "sd_theirs": float(np.std(x, ddof=1)) if len(x) > 1 else float("nan"),
           "sd_pemj": float(np.std(y, ddof=1)) if len(y) > 1 else float("nan")}
    if len(x) < 2 or len(y) < 2:
        return {**out, "welch_p": float("nan"), "mann_whitney_p": float("nan"), "hedges_g": float("nan"),
                "difference": out["mean_theirs"] - out["mean_pemj"], "difference_ci95": [float("nan")] * 2}
    if np.ptp(np.concatenate([x, y])) == 0:  # one constant on both sides (e.g. a fixed σ): nothing to test
        return {**out, "welch_p": 1.0, "mann_whitney_p": 1.0, "hedges_g": 0.0, "difference": 0.0,
                "difference_ci95": [0.0, 0.0], "constant": True}
    welch = stats.ttest_ind(x, y, equal_var=False)
    interval = welch.confidence_interval(0.95)
    return {**out, "welch_p": float(welch.pvalue), "mann_whitney_p": float(stats.mannwhitneyu(x, y).pvalue),
            "hedges_g": hedges_g(np.asarray(x), np.asarray(y)), "difference": out["mean_theirs"] - out["mean_pemj"],
            "difference_ci95": [float(interval.low), float(interval.high)]}


def final(curve: np.ndarray, length: int) -> float:
    window = max(1, int(round(FINAL_FRACTION * length)))
    return float(np.mean(curve[length - window:length]))


def compare(theirs: list[dict], pemj: list[dict], length: int) -> dict[str, dict]:
    """The measures of issue 37 at ``length`` iterations, theirs against pemj."""
    updates = length // MSE_UPDATE_PERIOD
    measures = {
        "forward_mse_final": lambda r: final(r["forward_mse"], length),
        "inverse_mse_final": lambda r: final(r["inverse_mse"], length),
        "sigma_mean": lambda r: float(np.mean(r["sigma"][:updates])) if updates else float("nan"),
        "buffer_size_final": lambda r: float(r["buffer_size"][:updates][-1]) if updates else float("nan"),
        "goal_switches": lambda r: float(switches(r["goals"][:length - int(np.sum(r["random"][:length]))])),
        "random_commands": lambda r: float(np.sum(r["random"][:length])),
        "memory_at_end": lambda r: float(r["memory"][length]),
        "samples_per_iteration": lambda r: float(r["samples"][length] / length),
    }
    from pemj.presentation.statistics import holm

    results = {name: two_sample(np.array([f(r) for r in theirs]), np.array([f(r) for r in pemj]))
               for name, f in measures.items()}
    tested = [name for name, r in results.items() if np.isfinite(r["welch_p"]) and not r.get("constant")]
    for name, p_holm in zip(tested, holm([results[name]["welch_p"] for name in tested]) if tested else []):
        results[name]["welch_p_holm"] = p_holm
    for r in results.values():
        r.setdefault("welch_p_holm", float("nan"))
    return results


def band(curves: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from pemj.presentation.statistics import mean_and_halfwidth

    stacked = np.vstack(curves)
    mean, half = mean_and_halfwidth(stacked)
    return mean, mean - half, mean + half


def draw_band(ax, x: np.ndarray, curves: list[np.ndarray], colour: str, label: str) -> None:
    """The curves' mean as a line and its 95 % t-band, on ``ax``."""
    mean, low, high = band(curves)
    ax.plot(x, mean, color=colour, label=label)
    ax.fill_between(x, low, high, color=colour, alpha=0.25, linewidth=0)


def draw(sides: dict[int, tuple[list, list]], length: int, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"theirs": "tab:red", "pemj": "tab:blue"}
    paths = []
    fig, axes = plt.subplots(2, len(sides), figsize=(5.5 * len(sides), 7), squeeze=False)
    for column, (experiment, (theirs, pemj)) in enumerate(sides.items()):
        for row, key in enumerate(("forward_mse", "inverse_mse")):
            ax = axes[row][column]
            x = np.arange(length)
            for label, runs in (("theirs", theirs), ("pemj", pemj)):
                if not runs:
                    continue
                draw_band(ax, x, [r[key][:length] for r in runs], colours[label], f"{label} ({len(runs)} runs)")
            reference = (pemj[0]["reference"] if pemj else {}).get(
                "forward_mean" if key == "forward_mse" else "inverse_mean")
            if reference is not None:
                ax.axhline(reference, color="grey", linestyle="--", label="predict the mean")
            ax.set_title(f"exp{experiment}: {key.replace('_', ' ')}")
            ax.set_xlabel("iteration")
            ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "mse.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    panels = [("sigma", "σ at each MSE update", True), ("buffer_size", "goal buffer size at each MSE update", True),
              ("memory", "memory size", False), ("samples", "samples observed", False)]
    fig, axes = plt.subplots(len(panels), len(sides), figsize=(5.5 * len(sides), 11), squeeze=False)
    for column, (experiment, (theirs, pemj)) in enumerate(sides.items()):
        for row, (key, title, per_update) in enumerate(panels):
            ax = axes[row][column]
            n = length // MSE_UPDATE_PERIOD if per_update else length + 1
            for label, runs in (("theirs", theirs), ("pemj", pemj)):
                usable = [r[key][:n] for r in runs if len(r[key]) >= n]
                if not usable or n == 0:
                    continue
                x = (np.arange(n) + 1) * MSE_UPDATE_PERIOD if per_update else np.arange(n)
                draw_band(ax, x, usable, colours[label], f"{label} ({len(usable)})")
            ax.set_title(f"exp{experiment}: {title}")
            ax.set_xlabel("iteration")
            ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "dynamics.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def claim(sides: dict[int, tuple[list, list]], length: int) -> dict[str, dict]:
    """The paper's main claim inside each program: exp4 (moving goals, adaptive σ) ends with a lower MSE than exp7
    (fixed goals, fixed σ), over each side's own runs at ``length`` iterations. Per side and model: both means and
    sds, Welch's two-sided p and its one-sided p for "exp4 lower", Mann-Whitney's two-sided p and Hedges' g
    (exp4 − exp7 over the pooled sd; negative: exp4 lower). Empty when one of the two experiments is missing."""
    from scipy import stats

    from pemj.presentation.statistics import hedges_g

    if 4 not in sides or 7 not in sides:
        return {}
    out: dict[str, dict] = {}
    for index, side in enumerate(("theirs", "pemj")):
        for model in ("forward", "inverse"):
            x = np.array([final(r[f"{model}_mse"], length) for r in sides[4][index]])
            y = np.array([final(r[f"{model}_mse"], length) for r in sides[7][index]])
            welch = stats.ttest_ind(x, y, equal_var=False)
            one_sided = stats.ttest_ind(x, y, equal_var=False, alternative="less")
            out[f"{side}_{model}"] = {"exp4_mean": float(np.mean(x)), "exp4_sd": float(np.std(x, ddof=1)),
                                      "exp7_mean": float(np.mean(y)), "exp7_sd": float(np.std(y, ddof=1)),
                                      "n_exp4": len(x), "n_exp7": len(y), "welch_p": float(welch.pvalue),
                                      "welch_p_exp4_lower": float(one_sided.pvalue),
                                      "mann_whitney_p": float(stats.mannwhitneyu(x, y).pvalue),
                                      "hedges_g": hedges_g(x, y)}
    return out


def markdown(results: dict, length: int, claims: dict | None = None) -> str:
    lines = [f"# Theirs against pemj at {length} iterations", "",
             "Means ± sd over runs; p: Welch's t-test (and Holm-corrected over the measures of an experiment), and "
             "Mann-Whitney U; g: Hedges' g (theirs − pemj over the pooled sd); Δ: theirs − pemj with its 95 % Welch "
             "interval.", ""]
    for experiment, measures in results.items():
        lines += [f"## {experiment}", "", "| measure | theirs | pemj | Δ [95 % CI] | g | Welch p | Holm | M-W p |",
                  "|---|---|---|---|---|---|---|---|"]
        for name, r in measures.items():
            low, high = r["difference_ci95"]
            lines.append(f"| {name} | {r['mean_theirs']:.4g} ± {r['sd_theirs']:.2g} (n={r['n_theirs']}) | "
                         f"{r['mean_pemj']:.4g} ± {r['sd_pemj']:.2g} (n={r['n_pemj']}) | {r['difference']:.3g} "
                         f"[{low:.3g}, {high:.3g}] | {r['hedges_g']:.2f} | {r['welch_p']:.3g} | "
                         f"{r['welch_p_holm']:.3g} | {r['mann_whitney_p']:.3g} |")
        lines.append("")
    if claims:
        lines += ["## The paper's claim inside each program: exp4 ends lower than exp7", "",
                  "Final MSE (mean of the last 10 %) over each side's own runs; g: Hedges' g of exp4 − exp7 "
                  "(negative: exp4 lower); one-sided p: Welch's for \"exp4 lower\".", "",
                  "| side, model | exp4 | exp7 | g | Welch p | one-sided p | M-W p |", "|---|---|---|---|---|---|---|"]
        for name, r in claims.items():
            lines.append(f"| {name.replace('_', ', ')} | {r['exp4_mean']:.4g} ± {r['exp4_sd']:.2g} (n={r['n_exp4']}) | "
                         f"{r['exp7_mean']:.4g} ± {r['exp7_sd']:.2g} (n={r['n_exp7']}) | {r['hedges_g']:.2f} | "
                         f"{r['welch_p']:.3g} | {r['welch_p_exp4_lower']:.3g} | {r['mann_whitney_p']:.3g} |")
        lines.append("")
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--theirs", required=True, type=Path, help="the harness's work folder")
    parser.add_argument("--pemj", required=True, type=Path, help="pemj's grid with configs/authors.yaml")
    parser.add_argument("--out", required=True, type=Path, help="where the comparison goes")
    parser.add_argument("--iterations", type=int, help="compare at most this many iterations")
    args = parser.parse_args()
    sides = {e: (their_runs(args.theirs, e), pemj_runs(args.pemj, e)) for e in EXPERIMENTS}
    sides = {e: pair for e, pair in sides.items() if pair[0] and pair[1]}
    if not sides:
        print("compare: no experiment has finished runs on both sides yet", file=sys.stderr)
        return 2
    length = min(min(len(r["forward_mse"]) for r in theirs + pemj) for theirs, pemj in sides.values())
    length = min(length, args.iterations or length)
    args.out.mkdir(parents=True, exist_ok=True)
    results = {f"exp{e}": compare(theirs, pemj, length) for e, (theirs, pemj) in sides.items()}
    claims = claim(sides, length)
    seconds = {f"exp{e}": [r["harness"]["s_per_iteration"] for r in theirs] for e, (theirs, _) in sides.items()}
    (args.out / "comparison.json").write_text(json.dumps({"iterations": length, "measures": results,
                                                          "exp4_against_exp7": claims,
                                                          "their_s_per_iteration": seconds}, indent=2) + "\n")
    (args.out / "comparison.md").write_text(markdown(results, length, claims))
    figures = draw(sides, length, args.out)
    print(f"compare: {', '.join(f'exp{e}: {len(t)} runs of theirs, {len(p)} of pemj' for e, (t, p) in sides.items())}"
          f"; at {length} iterations; {args.out / 'comparison.md'}, {', '.join(str(f) for f in figures)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
