"""Figures of a CAE pretraining: the loss curve and frames beside their decodings.

matplotlib is imported inside the functions that draw, so importing pemj never needs it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np


def plot_loss_curve(history: Mapping[str, Sequence[float]], path: str | Path, title: str = "") -> Path:
    """Train and validation reconstruction MSE per epoch (log scale) → PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    ax.plot(history["epoch"], history["train_loss"], marker="o", ms=3, label="train (dataset − test set)")
    ax.plot(history["epoch"], history["val_loss"], marker="s", ms=3, label="test set")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE per pixel (pixels in [0, 1])")
    ax.set_title(title or "CAE pretraining")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_reconstructions(frames: np.ndarray, decoded: np.ndarray, path: str | Path, title: str = "") -> Path:
    """Row 1: uint8 frames (n, 64, 64); row 2: their decodings (n, 64, 64) in [0, 1] → PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = len(frames)
    fig, axes = plt.subplots(2, n, figsize=(1.4 * n, 3.2), dpi=120, squeeze=False)
    for i in range(n):
        axes[0, i].imshow(frames[i], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        axes[1, i].imshow(decoded[i], cmap="gray", vmin=0, vmax=1, interpolation="nearest")
        for ax in axes[:, i]:
            ax.set_xticks([])
            ax.set_yticks([])
    axes[0, 0].set_ylabel("frame")
    axes[1, 0].set_ylabel("decoded")
    fig.suptitle(title or "CAE: test frames and their reconstructions", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
