"""The learnability figure of ``pemj diagnose`` (:mod:`pemj.experiment.diagnose`), one PNG of three panels.

matplotlib is imported inside the function that draws, so importing pemj never needs it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

FIGURE_DPI = 110


def plot_learnability(result: Mapping[str, Any], path: str | Path, title: str) -> Path:
    """Code distance against displacement, the affine maps' R² (where the camera looks: the criterion; its heading;
    the joints), and offline F's test MSE against its references (predict-the-mean, untrained F) → PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pemj.experiment.diagnose import DECORRELATED_FRACTION, MAX_FORWARD_RATIO, MIN_AFFINE_R2

    path = Path(path)
    profile, affine = result["code_distance"], result["affine_inverse"]
    refs, offline = result["references"], result["offline"]
    figure, axes = plt.subplots(1, 3, figsize=(15, 4.4))

    axis = axes[0]
    axis.errorbar(profile["displacement_mm"], profile["mean"], yerr=profile["std"], marker="o", ms=4,
                  capsize=2, label="pairs d mm apart (mean ± sd)")
    axis.axhline(profile["random_pairs"], color="k", ls="--", lw=1, label="random pairs")
    axis.axhline(DECORRELATED_FRACTION * profile["random_pairs"], color="0.5", ls=":", lw=1,
                 label=f"{DECORRELATED_FRACTION:.2f} × random pairs")
    if profile["decorrelation_mm"] is not None:
        axis.axvline(profile["decorrelation_mm"], color="C3", lw=1,
                     label=f"decorrelation length {profile['decorrelation_mm']:.0f} mm")
    axis.set_xscale("log")
    axis.set_xlabel("displacement on the desk, mm")
    axis.set_ylabel("code distance (Euclidean, 32-D)")
    axis.set_title("code distance against displacement")
    axis.legend(fontsize=8)
    axis.grid(alpha=0.3, which="both")

    axis = axes[1]
    view = result.get("affine_view")
    if view is None:  # diagnostics from before the bodies: the position map alone
        names, values = ["x", "y", "both"], [affine["r2_x"], affine["r2_y"], affine["r2"]]
        criterion = affine["r2"]
        quantity, caption = "position", (f"(test MSE {affine['test_mse']:.3f}, constant {affine['constant_mse']:.3f}, "
                                         "normalised units²)")
    else:
        names = ["look x", "look y", "look point"]
        values = [view["r2_look_x"], view["r2_look_y"], view["r2_look"]]
        criterion = view["r2_look"]
        if view.get("r2_heading") is not None:
            names.append("heading")
            values.append(view["r2_heading"])
        names.append(f"joints ({len(affine.get('r2_axes', [0, 0]))})")
        values.append(affine["r2"])
        quantity, caption = "where the camera looks", f"(look point RMSE {view['look_rmse_mm']:.0f} mm)"
    colours = ["C0", "C0", "C2" if criterion >= MIN_AFFINE_R2 else "C3"] + ["0.6"] * (len(values) - 3)
    axis.bar(names, values, color=colours)
    axis.axhline(MIN_AFFINE_R2, color="k", ls="--", lw=1, label=f"criterion R² ≥ {MIN_AFFINE_R2}")
    axis.axhline(0.0, color="k", lw=0.8)
    for k, value in enumerate(values):
        axis.text(k, max(value, 0) + 0.02, f"{value:.2f}", ha="center", fontsize=9)
    axis.set_ylim(min(0.0, min(values) - 0.05), 1.05)
    axis.set_ylabel("R² on the test set")
    axis.set_title(f"affine code → {quantity} map\n{caption}")
    axis.tick_params(axis="x", labelsize=8)
    axis.legend(fontsize=8, loc="lower right")
    axis.grid(alpha=0.3, axis="y")

    axis = axes[2]
    axis.plot(offline["updates"], offline["forward_mse"], marker=".", label="offline F (uniform memory)")
    axis.axhline(refs["forward_mean"], color="k", ls="--", lw=1,
                 label=f"predict the mean code ({refs['forward_mean']:.3f})")
    axis.axhline(MAX_FORWARD_RATIO * refs["forward_mean"], color="C2", ls="-.", lw=1,
                 label=f"criterion: {MAX_FORWARD_RATIO} × predict-the-mean")
    top = max(np.nanmax(offline["forward_mse"][1:] or offline["forward_mse"]), refs["forward_mean"]) * 1.15
    untrained = float(offline["untrained_forward"])
    if untrained <= top:
        axis.axhline(untrained, color="0.5", ls=":", lw=1, label=f"untrained F ({untrained:.3f})")
    else:  # above the axis: say so instead of listing a line that is not drawn
        axis.plot([], [], " ", label=f"untrained F: {untrained:.3f}, above the axis")
    axis.set_ylim(0.0, top)
    axis.set_xlabel(f"offline updates (one epoch over {offline['memory_size']} + 16 samples)")
    axis.set_ylabel("forward test MSE (summed over 32 dims)")
    ratio = result["criteria"]["forward_ratio"]["value"]
    axis.set_title(f"offline F: final {offline['final_forward']:.3f} = {ratio:.2f} × mean")
    axis.legend(fontsize=8)
    axis.grid(alpha=0.3)

    verdict = "learnable" if result["learnable"] else "not learnable"
    figure.suptitle(f"{title}: {verdict}")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=FIGURE_DPI)
    plt.close(figure)
    return path
