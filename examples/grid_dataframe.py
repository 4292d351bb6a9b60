"""A grid's results as one pandas DataFrame, and one figure from it: forward MSE per experiment.

    python examples/grid_dataframe.py --grid runs/grid --figure forward_mse.png

Without ``--grid`` it first runs a small grid in a temporary folder (``--configs``, default
configs/tiny.yaml, ``--seeds`` seeds, ``--iterations`` each). Needs pandas and matplotlib
(``pip install 'pemj[pandas]'``).
"""

import argparse
import sys
import tempfile
from pathlib import Path

import pemj  # first: it pins the numeric kernels before NumPy loads (README, "Reproducible to the bit")

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_forward_mse(table, path: Path) -> Path:
    """Mean forward MSE over seeds against iteration, one line per experiment, the seeds' range shaded."""
    curves = table.groupby(["experiment", "iteration"])["forward_mse"].agg(["mean", "min", "max"]).reset_index()
    figure, axis = plt.subplots(figsize=(6, 3.5))
    for experiment, curve in curves.groupby("experiment"):
        seeds = table.loc[table["experiment"] == experiment, "seed"].nunique()
        axis.plot(curve["iteration"], curve["mean"], label=f"{experiment} ({seeds} seeds)")
        axis.fill_between(curve["iteration"], curve["min"], curve["max"], alpha=0.2)
    axis.set(xlabel="iteration", ylabel="forward-model test MSE", title="Forward MSE per experiment")
    axis.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def main() -> None:
    tiny = Path(__file__).resolve().parents[1] / "configs" / "tiny.yaml"
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", help="a 'pemj grid' --out folder (default: run a small grid first)")
    parser.add_argument("--configs", nargs="+", default=[str(tiny)], help="configs of the small grid")
    parser.add_argument("--seeds", type=int, default=2, help="seeds of the small grid (default 2)")
    parser.add_argument("--iterations", type=int, help="iterations of the small grid's runs (default: the configs')")
    parser.add_argument("--figure", default="forward_mse.png", help="where to write the figure")
    args = parser.parse_args()
    try:  # checked before the grid runs, not after it
        import pandas  # noqa: F401
    except ImportError:
        sys.exit("grid_dataframe.py needs pandas: pip install 'pemj[pandas]'")
    with tempfile.TemporaryDirectory() as scratch:
        grid = Path(args.grid) if args.grid else Path(scratch) / "grid"
        if not args.grid:
            pemj.run_grid(args.configs, grid, seeds=args.seeds, iterations=args.iterations, workers=1)
        table = pemj.load_grid_metrics(grid, as_frame=True).reset_index()  # indexed by experiment, seed, iteration
    final = table.sort_values("iteration").groupby(["experiment", "seed"]).tail(1)
    print(final[["experiment", "seed", "iteration", "forward_mse", "inverse_mse"]].to_string(index=False))
    print(f"wrote {plot_forward_mse(table, Path(args.figure))}")


if __name__ == "__main__":
    main()
