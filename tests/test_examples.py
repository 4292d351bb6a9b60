"""Every script in examples/ runs on a tiny config and does what its docstring says."""

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.gl, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
TINY = str(ROOT / "configs" / "tiny.yaml")


def _example(name, *args, cwd):
    result = subprocess.run([sys.executable, str(EXAMPLES / name), *args], cwd=cwd, capture_output=True, text=True,
                            timeout=600, env=os.environ.copy())
    assert result.returncode == 0, result.stderr[-3000:]
    assert "could not be pinned" not in result.stderr, "every example imports pemj first, so its runs are portable"
    return result.stdout


def test_every_example_has_a_test():
    tested = set(re.findall(r'_example\("([a-z0-9_]+\.py)"', Path(__file__).read_text()))
    assert {path.name for path in EXAMPLES.glob("*.py")} == tested


def test_random_babbling(tmp_path):
    pytest.importorskip("gymnasium")
    out = _example("random_babbling.py", "--steps", "12", "--seed", "3", "--out", "babbling.npz", cwd=tmp_path)
    assert re.search(r"12 random moves: \d+% of the 10x10 workspace cells visited", out)
    data = np.load(tmp_path / "babbling.npz")
    assert data["frames"].shape == (13, 64, 64) and data["positions"].shape == (13, 2)
    assert len({frame.tobytes() for frame in data["frames"]}) == 13


def test_custom_goal_selection_against_the_papers_rule(tmp_path, tiny_cache):
    out = _example("custom_goal_selection.py", "--config", TINY, "--seeds", "2", "--iterations", "12",
                   "--out", "runs", cwd=tmp_path)
    assert re.search(r"^paper: final forward MSE [\d.]+ ± [\d.]+ \(mean ± sd over 2 seeds\)$", out, re.M)
    assert re.search(r"^softmax: final forward MSE [\d.]+ ± [\d.]+ \(mean ± sd over 2 seeds\)$", out, re.M)
    assert len(list((tmp_path / "runs").glob("*/seed*/metrics.csv"))) == 4
    assert "goal_selector" in (tmp_path / "runs" / "softmax" / "seed0" / "run.json").read_text()


def test_grid_dataframe_makes_a_small_grid_and_plots_it(tmp_path, tiny_cache):
    pytest.importorskip("pandas")
    out = _example("grid_dataframe.py", "--configs", TINY, "--seeds", "2", "--iterations", "8",
                   "--figure", "mse.png", cwd=tmp_path)
    assert re.search(r"^ *tiny +0 +7 ", out, re.M) and re.search(r"^ *tiny +1 +7 ", out, re.M), \
        "the last iteration of each seed, an integer as load_metrics types it"
    assert (tmp_path / "mse.png").stat().st_size > 10_000


def test_baseline_against_exp4_on_the_tiny_world(tmp_path, tiny_cache):
    out = _example("baseline_against_exp4.py", "--baseline", "learning_progress", "--seeds", "1",
                   "--iterations", "12", "--out", "grid", cwd=tmp_path)
    assert re.search(r"^forward MSE: exp4 [\d.]+, learning_progress [\d.]+, difference [-+][\d.]+ "
                     r"\(Welch p = ([\d.e-]+|nan), 1 seed each\)$", out, re.M)
    assert len(re.findall(r"^(exp4|learning_progress) +0 ", out, re.M)) == 2
    assert sorted(p.parent.parent.name for p in (tmp_path / "grid").glob("*/seed*/metrics.csv*")) == \
        ["exp4", "learning_progress"]
    assert "warning" not in out.lower()
