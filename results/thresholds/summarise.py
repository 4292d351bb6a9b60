"""Does σ follow the MSE slope? One row per run folder given on the command line.

    python results/thresholds/summarise.py RUN_DIR [RUN_DIR ...]

At the MSE-buffer updates after the second (the first two have no slope): σ's share at its minimum,
strictly between, at its maximum; flips straight from one end to the other between consecutive
updates; Spearman's ρ between σ and the raw MSE-buffer slope (per entry, MSE units). Prints a
markdown table.
"""

import sys

import numpy as np
import yaml
from scipy import stats

from pemj.runlog import RunLog

print("| run | threshold_units | updates | σ at min | σ between | σ at max | end-to-end flips | ρ(σ, raw slope) |")
print("|---|---|---|---|---|---|---|---|")
for folder in sys.argv[1:]:
    log = RunLog(folder)
    metrics = log.read_metrics()
    monitor = yaml.safe_load(open(f"{folder}/config.yaml"))["monitor"]
    rows = np.flatnonzero(metrics["mse_updated"] == 1)[2:]
    sigma, slope = metrics["sigma"][rows], metrics["mse_slope"][rows]
    low, high = monitor["sigma_min"], monitor["sigma_max"]
    at_min, at_max = np.isclose(sigma, low), np.isclose(sigma, high)
    ends = np.where(at_min, -1, np.where(at_max, 1, 0))
    flips = int(np.sum(ends[1:] * ends[:-1] == -1))
    rho = stats.spearmanr(sigma, slope)[0] if np.ptp(sigma) > 0 else float("nan")
    print(f"| {folder} | {monitor['threshold_units']} | {rows.size} | {at_min.mean():.0%} | "
          f"{(~at_min & ~at_max).mean():.0%} | {at_max.mean():.0%} | {flips} | "
          + ("n/a (σ constant)" if np.isnan(rho) else f"{rho:.2f}") + " |")
