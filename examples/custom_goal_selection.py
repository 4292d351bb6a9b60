"""A custom goal-selection rule plugged into pemj's loop, compared with the paper's rule over a few seeds.

    python examples/custom_goal_selection.py --config configs/exp0.yaml --seeds 3 --iterations 1000

The custom rule samples goals in proportion to their learning progress (a softmax over the negative
goal slopes, as explauto-style "interest" models do) instead of the paper's keep-while-improving
rule with its minimum dwell. Both run through ``pemj.run_experiment(config, out, goal_selector=…)``;
the rule is the only thing that differs. Prints each run's final forward MSE and goal switching.
"""

import argparse
import tempfile
from pathlib import Path

import pemj  # first: it pins the numeric kernels before NumPy loads (README, "Reproducible to the bit")

import numpy as np  # noqa: E402

FINAL_ROWS = 10
"""The final forward MSE is the mean over this many last iterations."""


class SoftmaxProgressSelector:
    """Goal g with probability ∝ exp(−slope_g / TEMPERATURE), drawn afresh at every iteration.

    Slopes are in the run's threshold units (t statistics by default); a goal whose buffer is still
    too short for a slope (NaN) counts as slope 0. Built by the loop as ``(n_goals, monitor, rng)``.
    """

    TEMPERATURE = 1.0

    def __init__(self, n_goals: int, monitor, rng: np.random.Generator) -> None:
        self.n_goals = n_goals
        self.rng = rng

    def select(self, slopes: np.ndarray) -> int:
        interest = -np.nan_to_num(np.asarray(slopes, dtype=np.float64), nan=0.0) / self.TEMPERATURE
        weights = np.exp(interest - interest.max())
        return int(self.rng.choice(self.n_goals, p=weights / weights.sum()))

    def state(self) -> dict:
        return {"rng": self.rng.bit_generator.state}

    def restore(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]


RULES = {"paper": None, "softmax": SoftmaxProgressSelector}
"""Rule name → goal-selector factory (None: the paper's rule)."""


def summary(metrics: dict[str, np.ndarray]) -> dict[str, float]:
    goals = metrics["goal"]
    return {"final_forward_mse": float(np.mean(metrics["forward_mse"][-FINAL_ROWS:])),
            "goal_switches": int(np.count_nonzero(np.diff(goals))), "goals_visited": len(np.unique(goals))}


def compare(config_file: str, seeds: int, iterations: int | None, out: Path) -> dict[str, list[dict]]:
    results: dict[str, list[dict]] = {rule: [] for rule in RULES}
    for seed in range(seeds):
        overrides = {"run.seed": seed, **({"run.iterations": iterations} if iterations else {})}
        config = pemj.make_config(config_file, overrides=overrides)
        for rule, factory in RULES.items():
            run = pemj.run_experiment(config, out / rule / f"seed{seed}", goal_selector=factory, plots=False,
                                      as_frame=False)
            results[rule].append({"seed": seed, **summary(run.metrics)})
    return results


def main() -> None:
    tiny = Path(__file__).resolve().parents[1] / "configs" / "tiny.yaml"
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(tiny), help="experiment config (default: configs/tiny.yaml)")
    parser.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 per rule (default 3)")
    parser.add_argument("--iterations", type=int, help="iterations per run (default: the config's)")
    parser.add_argument("--out", help="folder for the run folders (default: a temporary folder)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        results = compare(args.config, args.seeds, args.iterations, Path(args.out or scratch))
    print(f"{'rule':8} {'seed':>4} {'final forward MSE':>18} {'goal switches':>14} {'goals visited':>14}")
    for rule, rows in results.items():
        for row in rows:
            print(f"{rule:8} {row['seed']:>4} {row['final_forward_mse']:>18.5f} {row['goal_switches']:>14} "
                  f"{row['goals_visited']:>14}")
    for rule, rows in results.items():
        final = np.array([row["final_forward_mse"] for row in rows])
        print(f"{rule}: final forward MSE {final.mean():.5f} ± {final.std(ddof=1) if len(final) > 1 else 0.0:.5f} "
              f"(mean ± sd over {len(final)} seeds)")


if __name__ == "__main__":
    main()
