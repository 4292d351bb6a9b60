"""tools/authors/compare.py (issue 37): their logs read as their program writes them, and the two-sample
comparison at equal iterations. Needs none of their code and no TensorFlow."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def compare():
    spec = importlib.util.spec_from_file_location("authors_compare", ROOT / "tools" / "authors" / "compare.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _their_run(folder: Path, iterations: int, level: float, rng: np.random.Generator) -> None:
    """A run folder as their program and the harness leave it: results/*.npy, observed.csv, harness.json."""
    results = folder / "results"
    results.mkdir(parents=True)
    np.save(results / "mse_fwd.npy", level + 0.01 * rng.standard_normal(iterations))
    np.save(results / "mse_inv.npy", 0.1 + 0.01 * rng.standard_normal(iterations))
    updates = iterations // 40
    np.save(results / "im_std_dev_exploration_noise.npy", np.full(updates, 0.05))
    np.save(results / "im_history_buffer_pe_max_size.npy", np.full(updates, 10))
    np.save(results / "im_history_selected_goals.npy", np.repeat(np.arange(4), iterations // 4 - 1))
    rows = ["iteration,wall_s,samples,memory_fwd,memory_inv,random_command"]
    rows += [f"{i},{i * 0.1:.1f},{80 * i},{min(i, 1000)},{min(i, 1000)},0" for i in range(iterations + 1)]
    (folder / "observed.csv").write_text("\n".join(rows) + "\n")
    (folder / "harness.json").write_text(json.dumps({"iterations": iterations, "s_per_iteration": 5.0}))


def _pemj_like(iterations: int, level: float, rng: np.random.Generator) -> dict:
    goals = np.repeat(np.arange(4), iterations // 4 - 1)
    return {"name": "seed", "forward_mse": level + 0.01 * rng.standard_normal(iterations),
            "inverse_mse": 0.1 + 0.01 * rng.standard_normal(iterations), "sigma": np.full(iterations // 40, 0.05),
            "buffer_size": np.full(iterations // 40, 10.0), "goals": goals,
            "samples": 80.0 * np.arange(iterations + 1), "memory": np.minimum(np.arange(iterations + 1), 1000),
            "random": np.zeros(iterations), "reference": {}}


def test_their_logs_are_read_and_a_run_without_its_harness_record_is_left_out(compare, tmp_path):
    rng = np.random.default_rng(0)
    for run in range(3):
        _their_run(tmp_path / "exp4" / f"run_{run}", 200, 2.0, rng)
    (tmp_path / "exp4" / "run_3" / "results").mkdir(parents=True)  # killed: no harness.json
    runs = compare.their_runs(tmp_path, 4)
    assert [r["name"] for r in runs] == ["run_0", "run_1", "run_2"]
    assert len(runs[0]["forward_mse"]) == 200 and runs[0]["samples"][200] == 16_000
    assert compare.switches(runs[0]["goals"]) == 3


def test_same_program_twice_is_no_difference_and_a_shifted_one_is(compare):
    rng = np.random.default_rng(1)
    theirs = [_pemj_like(200, 2.0, rng) for _ in range(5)]
    same = [_pemj_like(200, 2.0, rng) for _ in range(10)]
    shifted = [_pemj_like(200, 2.5, rng) for _ in range(10)]
    alike = compare.compare(theirs, same, 200)["forward_mse_final"]
    apart = compare.compare(theirs, shifted, 200)["forward_mse_final"]
    assert alike["difference_ci95"][0] < 0 < alike["difference_ci95"][1] and alike["welch_p"] > 0.01
    assert apart["welch_p"] < 1e-6 and apart["difference"] == pytest.approx(-0.5, abs=0.01)
    assert compare.compare(theirs, same, 200)["samples_per_iteration"]["mean_pemj"] == 80.0


def test_the_papers_claim_is_judged_inside_each_program(compare):
    """exp4 against exp7 within one side: a lower exp4 gives a negative g and a small one-sided p; equal programs
    give neither."""
    rng = np.random.default_rng(2)
    sides = {4: ([_pemj_like(200, 2.0, rng) for _ in range(5)], [_pemj_like(200, 2.0, rng) for _ in range(10)]),
             7: ([_pemj_like(200, 2.5, rng) for _ in range(5)], [_pemj_like(200, 2.0, rng) for _ in range(10)])}
    claims = compare.claim(sides, 200)
    assert claims["theirs_forward"]["hedges_g"] < -5 and claims["theirs_forward"]["welch_p_exp4_lower"] < 1e-6
    assert claims["pemj_forward"]["welch_p_exp4_lower"] > 0.01
    assert compare.claim({4: sides[4]}, 200) == {}
    assert "exp4 ends lower than exp7" in compare.markdown({}, 200, claims)
