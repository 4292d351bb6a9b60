"""The goal-spread figure: mean pairwise distances, the references, and plot_run writing it."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pemj.presentation.plots import (
    UNIT_SQUARE_MEAN_DISTANCE,
    _code_pair_reference,
    mean_pairwise_distance,
    plot_goal_spread,
    plot_run,
)

COMMITTED_RUN = Path(__file__).resolve().parents[1] / "results" / "exp4-seed0"


def test_mean_pairwise_distance_over_unordered_pairs():
    points = np.array([[[0.0, 0.0], [3.0, 4.0], [0.0, 0.0]],   # pairs: 5, 0, 5
                       [[1.0, 1.0], [1.0, 1.0], [1.0, 1.0]]])  # collapsed
    np.testing.assert_allclose(mean_pairwise_distance(points), [10 / 3, 0.0])


def test_unit_square_constant_matches_sampling():
    rng = np.random.default_rng(0)
    a, b = rng.random((2, 200_000, 2))
    assert np.linalg.norm(a - b, axis=1).mean() == pytest.approx(UNIT_SQUARE_MEAN_DISTANCE, abs=3e-3)
    assert UNIT_SQUARE_MEAN_DISTANCE == pytest.approx(0.5214, abs=1e-4)


def test_code_pair_reference_is_read_nested_or_dotted_and_otherwise_absent():
    assert _code_pair_reference({"reference": {"code_pair_distance": 1.25}}) == 1.25
    assert _code_pair_reference({"reference.code_pair_distance": 2}) == 2.0
    assert _code_pair_reference({"seed": 0}) is None
    assert _code_pair_reference({"reference": {"code_pair_distance": None}}) is None


def test_plot_goal_spread_writes_a_figure(tmp_path):
    rng = np.random.default_rng(1)
    goals = {"iterations": np.arange(0, 100, 25), "goals": rng.random((4, 9, 32)),
             "commands": rng.random((4, 9, 2))}
    for range_mm, reference in ((750.0, 1.1), (None, None)):
        path = plot_goal_spread(goals, tmp_path / f"spread_{range_mm}.png", "test", range_mm, reference)
        assert path.stat().st_size > 1000


@pytest.mark.skipif(not (COMMITTED_RUN / "goals.npz").is_file(), reason="no committed run folder")
def test_plot_run_writes_goal_spread_from_a_run_folder(tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(COMMITTED_RUN, folder, ignore=shutil.ignore_patterns("figures"))
    info = json.loads((folder / "run.json").read_text())
    info["reference"] = {"code_pair_distance": 1.0}
    (folder / "run.json").write_text(json.dumps(info))
    written = plot_run(folder)
    assert folder / "figures" / "goal_spread.png" in written
    assert (folder / "figures" / "goal_spread.png").stat().st_size > 1000
