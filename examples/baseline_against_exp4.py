"""One of the field's standard baselines against the paper's experiment 4, over a few seeds, in one grid.

    python examples/baseline_against_exp4.py --baseline learning_progress --seeds 3 --iterations 200

Both run the same loop, world, CAE, models, memory and test set; only how a command is chosen differs
(``configs/<baseline>.yaml``: random_motor, random_goal, learning_progress or prediction_error; docs/baselines.md).
By default on the tiny smoke-test world (``--world configs/tiny.yaml``), whose numbers carry no meaning: pass
``--world ""`` to run the real world (minutes a run). Prints each run's final forward and inverse MSE beside
predicting the mean, the share of the desk its moves visited, and Welch's t-test of exp4 against the baseline.
"""

import argparse
import tempfile
from pathlib import Path

import pemj  # first: it pins the numeric kernels before NumPy and SciPy load (README, "Reproducible to the bit")

import numpy as np  # noqa: E402
import yaml  # noqa: E402
from scipy import stats  # noqa: E402

from pemj.experiment.grid import parse_seeds  # noqa: E402
from pemj.presentation.report import visited_fraction  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FINAL_ROWS = 10
"""A run's final MSE is the mean over its last FINAL_ROWS iterations."""


def flat_keys(sections: dict) -> dict:
    """A config file's nested sections as dotted overrides, ``{"run.iterations": 40, ...}``: the world's config
    goes under both experiments (a grid's configs are its experiments, one each)."""
    return {f"{section}.{key}": value for section, values in sections.items() for key, value in values.items()}


def seed_of(run_dir: Path) -> int:
    """The seed of a grid's run folder (``<experiment>/seed<N>``)."""
    return int(run_dir.name.removeprefix("seed"))


def summarise(run_dir: Path) -> dict[str, float]:
    """Final MSEs, their predict-the-mean levels (run.json) and the share of desk cells the moves ended in."""
    import json

    metrics = pemj.load_metrics(run_dir, as_frame=False)
    reference = json.loads((run_dir / "run.json").read_text()).get("reference") or {}
    return {"seed": seed_of(run_dir), "forward": float(np.mean(metrics["forward_mse"][-FINAL_ROWS:])),
            "inverse": float(np.mean(metrics["inverse_mse"][-FINAL_ROWS:])),
            "forward_mean": float(reference.get("forward_mean", np.nan)),
            "inverse_mean": float(reference.get("inverse_mean", np.nan)),
            "visited": visited_fraction(metrics["position_x"], metrics["position_y"])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", default="random_goal",
                        choices=["random_motor", "random_goal", "learning_progress", "prediction_error"])
    parser.add_argument("--seeds", default="3", help="a count or a list such as 0-2,10 (default 3)")
    parser.add_argument("--iterations", type=int, default=200, help="iterations per run (default 200)")
    parser.add_argument("--world", default=str(ROOT / "configs" / "tiny.yaml"),
                        help="a config applied first, for the world (default: the tiny smoke-test world; '' none)")
    parser.add_argument("--out", help="the grid folder (default: a temporary folder)")
    args = parser.parse_args()
    configs = {"exp4": ROOT / "configs" / "exp4.yaml", args.baseline: ROOT / "configs" / f"{args.baseline}.yaml"}
    overrides = {**(flat_keys(yaml.safe_load(Path(args.world).read_text()) or {}) if args.world else {}),
                 "run.iterations": args.iterations, "run.video_frames": 0}
    chosen = set(parse_seeds(args.seeds))
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(args.out or scratch)
        pemj.run_grid([str(path) for path in configs.values()], out, seeds=args.seeds, overrides=overrides,
                      workers=1)
        rows = {name: [summarise(folder) for folder in sorted((out / name).glob("seed*"), key=seed_of)
                       if seed_of(folder) in chosen] for name in configs}
    print(f"{'experiment':18} {'seed':>4} {'forward MSE':>12} {'(mean code)':>12} {'inverse MSE':>12} "
          f"{'(mean pos.)':>12} {'desk visited':>13}")
    for name, runs in rows.items():
        for run in runs:
            print(f"{name:18} {run['seed']:>4} {run['forward']:>12.5f} {run['forward_mean']:>12.5f} "
                  f"{run['inverse']:>12.5f} {run['inverse_mean']:>12.5f} {run['visited']:>13.0%}")
    for key in ("forward", "inverse"):
        a = np.array([run[key] for run in rows["exp4"]])
        b = np.array([run[key] for run in rows[args.baseline]])
        p = stats.ttest_ind(a, b, equal_var=False).pvalue if len(a) > 1 and len(b) > 1 else float("nan")
        print(f"{key} MSE: exp4 {a.mean():.5f}, {args.baseline} {b.mean():.5f}, difference {a.mean() - b.mean():+.5f} "
              f"(Welch p = {p:.3g}, {len(a)} seed{'s' if len(a) != 1 else ''} each)")


if __name__ == "__main__":
    main()
