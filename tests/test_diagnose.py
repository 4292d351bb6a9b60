"""Learnability diagnostics: a smooth tiny world passes, a noise world fails, and the CLI writes its report."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pemj.common.config import ModelsConfig
from pemj.experiment.diagnose import (MAX_FORWARD_RATIO, MIN_AFFINE_R2, World, affine_inverse, code_distance_profile,
                                      diagnose)

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "tiny.yaml")
GRID_POINTS = 31
"""Synthetic worlds are a 31 × 31 grid over the 750 mm motor range (25 mm spacing)."""


def _grid_world(codes_of, seed: int = 0) -> World:
    """A synthetic world on a 31 × 31 grid of normalised positions, codes from ``codes_of(positions)``."""
    axis = np.linspace(0.0, 1.0, GRID_POINTS)
    positions = np.array([(x, y) for x in axis for y in axis])
    codes = codes_of(positions, np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 1)
    test = np.sort(rng.choice(len(positions), size=60, replace=False))
    train = np.setdiff1d(np.arange(len(positions)), test)
    return World(codes=codes, positions=positions, train=train, test=test, motor_range_mm=750.0)


def _smooth(positions, rng):
    """32 codes that vary smoothly with position: low-frequency waves through a sigmoid, in (0, 1)."""
    directions = rng.normal(size=(2, 32)) * 1.5
    phases = rng.uniform(0, 2 * np.pi, size=32)
    return 1.0 / (1.0 + np.exp(-2.0 * np.sin(positions @ directions + phases)))


def _noise(positions, rng):
    """32 codes drawn independently of position."""
    return rng.random((len(positions), 32))


def test_smooth_world_is_learnable():
    result = diagnose(_grid_world(_smooth), ModelsConfig(), seed=0, memory_size=300, updates=300, eval_every=50)
    assert result["affine_inverse"]["r2"] >= MIN_AFFINE_R2
    assert result["criteria"]["forward_ratio"]["value"] <= MAX_FORWARD_RATIO
    assert result["learnable"]
    assert result["offline"]["final_forward"] < result["offline"]["untrained_forward"]


def test_the_final_offline_mse_never_counts_the_untrained_models():
    """With fewer updates than three scores' worth, the last three scores once included the untrained one at update
    0, and the reference level came out near the mean of trained and untrained (a 7× level read as 200×)."""
    from pemj.experiment.diagnose import offline_forward

    world = _grid_world(_smooth)
    few = offline_forward(world, ModelsConfig(), seed=0, memory_size=100, updates=50, eval_every=50)
    assert few["updates"] == [0, 50]
    assert few["final_forward"] == few["forward_mse"][1] and few["final_inverse"] == few["inverse_mse"][1]
    many = offline_forward(world, ModelsConfig(), seed=0, memory_size=100, updates=200, eval_every=50)
    assert many["final_forward"] == float(np.mean(many["forward_mse"][-3:]))
    none = offline_forward(world, ModelsConfig(), seed=0, memory_size=100, updates=0, eval_every=50)
    assert none["final_forward"] == none["untrained_forward"]


def test_noise_world_is_not_learnable():
    result = diagnose(_grid_world(_noise), ModelsConfig(), seed=0, memory_size=300, updates=300, eval_every=50)
    assert result["affine_inverse"]["r2"] < 0.2
    assert result["criteria"]["forward_ratio"]["value"] > 0.9
    assert not result["learnable"]


def test_code_distance_grows_with_displacement_only_in_a_smooth_world():
    smooth = code_distance_profile(_grid_world(_smooth), np.random.default_rng(0), (25.0, 100.0, 400.0), 500)
    noise = code_distance_profile(_grid_world(_noise), np.random.default_rng(0), (25.0, 100.0, 400.0), 500)
    assert smooth["mean"][0] < smooth["mean"][1] < smooth["mean"][2]
    assert smooth["mean"][0] < 0.3 * smooth["random_pairs"]
    assert noise["mean"][0] == pytest.approx(noise["random_pairs"], rel=0.1)
    assert noise["decorrelation_mm"] is not None and noise["decorrelation_mm"] <= 25.0


def test_affine_inverse_is_exact_for_linear_codes():
    world = _grid_world(lambda p, rng: np.hstack([p, rng.random((len(p), 30))]))
    result = affine_inverse(world)
    assert result["r2"] == pytest.approx(1.0, abs=1e-9)
    assert result["test_mse"] == pytest.approx(0.0, abs=1e-12)


def test_diagnostics_are_deterministic():
    first = diagnose(_grid_world(_smooth), ModelsConfig(), seed=3, memory_size=100, updates=20, eval_every=10)
    second = diagnose(_grid_world(_smooth), ModelsConfig(), seed=3, memory_size=100, updates=20, eval_every=10)
    first["offline"].pop("seconds"), second["offline"].pop("seconds")
    assert json.dumps(first, sort_keys=True) == json.dumps(second, sort_keys=True)  # NaN-safe


def _pemj(*args, cwd):
    return subprocess.run([sys.executable, "-m", "pemj", *args], cwd=cwd, capture_output=True, text=True, timeout=300)


@pytest.mark.gl
def test_cli_diagnose_writes_table_figure_and_json(tiny_cache, tmp_path):
    out = tmp_path / "diag"
    result = _pemj("diagnose", "--config", TINY, "--updates", "20", "--memory", "100", "--out", str(out), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "learnable" in result.stdout.splitlines()[-1]
    data = json.loads((out / "diagnostics.json").read_text())
    assert data["samples"] == 256 and data["offline"]["updates"][-1] == 20
    assert set(data["criteria"]) == {"forward_ratio", "affine_r2"}
    assert "| affine inverse R² (test) |" in (out / "diagnostics.md").read_text()
    assert (out / "learnability.png").stat().st_size > 10_000
    assert "--memory" not in result.stderr
    large = _pemj("diagnose", "--config", TINY, "--updates", "20", "--memory", "100000", "--out", str(tmp_path / "d2"),
                  cwd=tmp_path)
    used = json.loads((tmp_path / "d2" / "diagnostics.json").read_text())["offline"]["memory_size"]
    assert large.returncode == 0 and used < 256
    assert (f"pemj: diagnose: --memory 100000 is more than this scan's reachable training samples allow; the "
            f"offline models used a memory of {used}") in large.stderr  # said, not done quietly


@pytest.mark.parametrize("args, message", [
    (["--updates", "0"], "--updates and --memory must be positive"),
    (["--seed", "-2"], "--seed must not be negative"),
    (["--dataset", "a.npz", "--jpeg-folder", "b"], "not both"),
    (["--dataset", "missing.npz"], "does not exist"),
    (["--jpeg-folder", "missing"], "does not exist"),
])
def test_cli_diagnose_refuses_bad_input_in_one_line(tmp_path, args, message):
    out = tmp_path / "diag"
    result = _pemj("diagnose", *args, "--out", str(out), cwd=tmp_path)
    assert result.returncode == 2
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert "Traceback" not in result.stderr
    assert not out.exists()


@pytest.mark.gl
def test_cli_diagnose_reads_a_jpeg_folder(tiny_cache, tmp_path):
    """A folder in the authors' x{XXX}_y{YYY}.jpeg layout, written by `pemj dataset`, can be diagnosed."""
    folder = tmp_path / "jpegs"
    written = _pemj("dataset", "--config", TINY, "--jpeg-folder", str(folder), cwd=tmp_path)
    assert written.returncode == 0, written.stderr
    out = tmp_path / "diag"
    result = _pemj("diagnose", "--config", TINY, "--jpeg-folder", str(folder), "--updates", "10", "--memory", "50",
                   "--out", str(out), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    data = json.loads((out / "diagnostics.json").read_text())
    assert data["samples"] == 256 and data["source"]["jpeg_folder"] == str(folder)
