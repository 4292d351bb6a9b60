"""Competence by execution (pemj.experiment.competence) and the outcome test goals (pemj.world.outcome_goals),
docs/competence.md."""

import dataclasses
import json

import numpy as np
import pytest

from pemj.common.config import EvaluationConfig, SimConfig, build_config

SMALL = EvaluationConfig(goals=40, candidates=4000, cell_mm=25.0, seed=3)
"""A small goal set: the arithmetic is the same as the default's, only fewer goals and candidates."""


def _flat_codes(frames):
    """A deterministic stand-in encoder: each frame's pixels in [0, 1], (k, 4096) float32."""
    return np.asarray(frames, dtype=np.float32).reshape(len(frames), -1) / 255.0


@pytest.fixture(scope="module")
def fake_gantry():
    from pemj.world.sim import Body

    with Body(SimConfig(), fake_camera=True) as body:
        yield body


def test_an_oracle_inverse_model_scores_zero(fake_gantry):
    from pemj.experiment.competence import execute
    from pemj.world.outcome_goals import build_test_goals

    goals = build_test_goals(fake_gantry, SMALL)
    codes = _flat_codes(goals.frames)
    reach = execute(goals.commands, fake_gantry, _flat_codes, goals, codes)
    assert np.all(reach.look_error_mm == 0.0) and np.all(reach.code_distance == 0.0)
    summary = reach.summary()
    assert summary["look_error_mm_mean"] == 0.0 and summary["code_distance_mean"] == 0.0
    assert summary["reached_25mm"] == 1.0 and summary["goals"] == SMALL.goals
    wrong = execute(np.full_like(goals.commands, 0.5), fake_gantry, _flat_codes, goals, codes)
    assert wrong.look_error_mm.mean() > 100.0, "a constant command is graded as far from most goals"
    assert wrong.look_error_mm.mean() == pytest.approx(goals.baseline_mm["centre"], rel=1e-12)


def test_every_goal_is_within_reach_and_the_cells_are_spread(fake_gantry):
    from pemj.world.outcome_goals import build_test_goals

    goals = build_test_goals(fake_gantry, SMALL)
    assert np.all((goals.commands >= 0.0) & (goals.commands <= 1.0)), "a goal's own command is a valid command"
    assert np.all(goals.look_mm >= 0.0) and np.all(goals.look_mm <= SimConfig().motor_range_mm), \
        "on the gantry every goal lies inside the commanded range (0-750 mm)"
    assert np.array_equal(np.floor(goals.look_mm / SMALL.cell_mm).astype(int), goals.cells)
    assert len(np.unique(goals.cells, axis=0)) == SMALL.goals, "one goal per chosen cell"
    assert goals.reachable_cells.min() == 0 and goals.reachable_cells.max() == 29, "750 mm of travel in 25 mm cells"
    assert len(goals.reachable_cells) > 0.95 * 30 * 30, "4,000 candidates miss few of the 900 cells"
    again = build_test_goals(fake_gantry, SMALL)
    assert np.array_equal(goals.commands, again.commands), "the set is fixed by its seed"
    other = build_test_goals(fake_gantry, dataclasses.replace(SMALL, seed=4))
    assert not np.array_equal(goals.commands, other.commands)


def test_farthest_point_order_covers_evenly():
    from pemj.world.outcome_goals import farthest_point_order

    grid = np.stack(np.meshgrid(np.arange(10.0), np.arange(10.0)), axis=-1).reshape(-1, 2)
    chosen = grid[farthest_point_order(grid, 4, 0)]
    assert {tuple(p) for p in chosen} == {(0.0, 0.0), (9.0, 9.0), (0.0, 9.0), (9.0, 0.0)}


def test_goal_file_round_trip(fake_gantry, tmp_path):
    from pemj.world.outcome_goals import build_test_goals, load_test_goals, save_test_goals

    goals = build_test_goals(fake_gantry, SMALL)
    loaded = load_test_goals(save_test_goals(goals, tmp_path / "goals.npz"))
    for name in ("commands", "look_mm", "heading_deg", "frames", "cells", "reachable_cells"):
        assert np.array_equal(getattr(goals, name), getattr(loaded, name))
    assert loaded.baseline_mm == goals.baseline_mm
    (tmp_path / "bad.npz").write_bytes(b"not a file of goals")
    from pemj.common.errors import PemjError

    with pytest.raises(PemjError, match="damaged"):
        load_test_goals(tmp_path / "bad.npz")


def test_heading_difference_wraps():
    from pemj.experiment.competence import heading_difference_deg

    assert heading_difference_deg(np.array([179.0, -170.0, 10.0]), np.array([-179.0, 170.0, 10.0])).tolist() \
        == pytest.approx([2.0, 20.0, 0.0])


def test_look_up_world_goals_reach_their_frames(fake_dataset):
    from pemj.experiment.competence import execute
    from pemj.world.lookup import LookupWorld
    from pemj.world.outcome_goals import build_test_goals

    sim = dataclasses.replace(SimConfig(), motor_range_mm=60.0)
    world = LookupWorld(sim, fake_dataset, 5.0)
    goals = build_test_goals(world, dataclasses.replace(SMALL, cell_mm=10.0, goals=20))
    codes = _flat_codes(goals.frames)
    reach = execute(goals.commands, world, _flat_codes, goals, codes)
    assert np.all(reach.look_error_mm == 0.0) and np.all(reach.code_distance == 0.0)


# --- in the loop ------------------------------------------------------------------------------------------

ITERATIONS = 30


@pytest.fixture(scope="module")
def fake_parts(fake_run_inputs):
    config = build_config([], [f"run.iterations={ITERATIONS}", "run.checkpoint_every=10", "run.video_frames=3",
                               "cae.epochs=1", "sim.motor_range_mm=60.0", "dataset.grid_max_mm=60.0",
                               "dataset.test_size=20", "evaluation.every=10", "evaluation.every_samples=200",
                               "evaluation.goals=20", "evaluation.candidates=2000", "evaluation.cell_mm=10.0"])
    return config, fake_run_inputs(config)


def _run(config, inputs, folder, **kwargs):
    from pemj.experiment.loop import start_run
    from pemj.world.sim import Gantry

    return start_run(config, folder, inputs=inputs, gantry=Gantry(config.sim, fake_camera=True), **kwargs)


def test_the_evaluation_leaves_metrics_byte_identical(fake_parts, tmp_path):
    from pemj.experiment.competence import read_competence

    config, inputs = fake_parts
    _run(config, inputs, tmp_path / "with")
    off = dataclasses.replace(config, evaluation=dataclasses.replace(config.evaluation, competence=False))
    _run(off, inputs, tmp_path / "without")
    assert (tmp_path / "with" / "metrics.csv").read_bytes() == (tmp_path / "without" / "metrics.csv").read_bytes()
    assert not (tmp_path / "without" / "competence.csv").exists()
    table = read_competence(tmp_path / "with")
    iterations = table["iteration"][table["schedule"] == "iterations"]
    assert iterations.tolist() == [0, 10, 20, 30]
    samples = table["budget"][table["schedule"] == "samples"]
    assert samples[0] == 0 and np.all(np.diff(samples) == 200)
    observed = table["samples_observed"][table["schedule"] == "samples"]
    assert np.all(observed >= samples), "a sample-schedule point comes once its budget is spent"
    from pemj.experiment.runlog import RunLog

    metrics = RunLog(tmp_path / "with").read_metrics()
    done = table["schedule"] == "iterations"
    assert table["samples_observed"][done][-1] == metrics["samples"].sum(), "samples observed = samples offered"
    assert table["memory_writes"][done][-1] <= table["samples_observed"][done][-1]


def test_an_evaluation_draws_nothing_and_moves_nothing(fake_parts):
    from pemj.experiment.loop import Experiment
    from pemj.world.sim import Gantry

    config, inputs = fake_parts
    experiment = Experiment(config, inputs, Gantry(config.sim, fake_camera=True))
    for _ in range(3):
        experiment.step()
    body, rng = experiment.gantry.state(), experiment.command_rng.bit_generator.state
    learner = experiment.learner.state()
    experiment.competence.last_iteration_evaluated = -1
    experiment.iteration = 0  # make the iteration schedule due
    assert experiment.evaluate_competence()
    assert np.array_equal(body, experiment.gantry.state())
    assert rng == experiment.command_rng.bit_generator.state
    after = experiment.learner.state()
    import torch

    flat = [(k, v) for k, v in learner.items() if isinstance(v, torch.Tensor)]
    assert all(torch.equal(v, after[k]) for k, v in flat)
    experiment.close()


class Interrupt(Exception):
    """Stands for a kill between two checkpoints."""


def test_a_resumed_run_has_the_competence_rows_of_an_uninterrupted_one(fake_parts, tmp_path):
    from pemj.experiment.loop import resume_run
    from pemj.world.sim import Gantry

    config, inputs = fake_parts
    _run(config, inputs, tmp_path / "whole")

    def interrupt(iteration):
        if iteration == 20:
            raise Interrupt

    with pytest.raises(Interrupt):
        _run(config, inputs, tmp_path / "cut", on_checkpoint=interrupt)
    resume_run(tmp_path / "cut", inputs=inputs, gantry=Gantry(config.sim, fake_camera=True))
    for name in ("metrics.csv", "competence.csv"):
        assert (tmp_path / "cut" / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name
    whole = np.load(tmp_path / "whole" / "competence_goals.npz")
    cut = np.load(tmp_path / "cut" / "competence_goals.npz")
    assert np.array_equal(whole["look_error_mm"], cut["look_error_mm"])


def test_a_run_from_before_the_evaluation_resumes_without_it():
    from pemj.common.config import config_from_dict, config_to_dict

    data = config_to_dict(build_config([], []))
    data.pop("evaluation")
    assert config_from_dict(data).evaluation.competence is False
    assert build_config([], []).evaluation.competence is True


# --- the report ----------------------------------------------------------------------------------------------

def _fake_competence_run(folder, seed, level, samples_per_iteration, rng):
    """A finished 300-iteration run folder (tests/test_report.py's fake) with competence rows whose reach error
    falls to ``level`` mm, observed at ``samples_per_iteration``."""
    from test_report import _fake_run

    from pemj.experiment.competence import CompetenceRecord, Reach

    _fake_run(folder, seed, 2.0, 1.0, rng)
    settings = EvaluationConfig(every=100, every_samples=10_000, goals=30)
    record = CompetenceRecord(settings, 300, goal_look_mm=rng.uniform(0, 750, (30, 2)),
                              baseline_mm={"centre": 300.0, "random": 400.0})
    for iteration in range(0, 301):
        if iteration:
            record.experience.add(samples_per_iteration, 5, 100.0, 1.0)
        points = record.due(iteration)
        if points:
            scale = level + (400.0 - level) * np.exp(-iteration / 60.0)
            errors = np.abs(rng.normal(scale, 0.1 * scale, 30))
            record.add(iteration, points, Reach(errors, errors / 1000.0, np.zeros(30)))
    record.write(folder)


def test_pemj_report_shows_the_competence_section(tmp_path):
    import subprocess
    import sys

    rng = np.random.default_rng(0)
    for name, level, samples in (("exp4", 60.0, 80), ("random_motor", 150.0, 400)):
        for seed in range(4):
            _fake_competence_run(tmp_path / "grid" / name / f"seed{seed}", seed, level, samples, rng)
    done = subprocess.run([sys.executable, "-m", "pemj", "report", str(tmp_path / "grid")], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    text = (tmp_path / "grid" / "report" / "report.md").read_text()
    assert "## Competence in the outcome space" in text
    assert "### At iteration 300" in text and "### At 20,000 samples observed" in text, \
        "equal samples: the largest budget every run reached (80 × 300 = 24,000 samples)"
    assert "| exp4 beats the baseline random_motor | **holds** |" in text
    for figure in ("competence_curves.png", "competence_iqm.png", "competence_improvement.png",
                   "competence_map.png"):
        assert (tmp_path / "grid" / "report" / figure).is_file(), figure
    saved = json.loads((tmp_path / "grid" / "report" / "report.json").read_text())["competence"]
    assert saved["equal_samples_budget"] == 20_000
    iqm = saved["budgets"]["at iteration 300"]["iqm"]
    assert iqm["exp4"]["low"] <= iqm["exp4"]["iqm"] <= iqm["exp4"]["high"] < iqm["random_motor"]["low"]


def test_the_bootstrap_intervals_are_the_same_every_time_and_leave_numpys_generator_alone():
    """rliable's stratified bootstrap resamples from NumPy's global generator; pemj seeds it for the call and puts
    it back, so a report recomputes exactly (in this process and in another) and the caller's stream is untouched."""
    import subprocess
    import sys

    from pemj.presentation.statistics import iqm_intervals, probability_better

    values = {"a": np.arange(10.0) * 1.3 + np.sin(np.arange(10.0)), "b": np.arange(10.0) ** 1.1}
    np.random.seed(7)
    before = np.random.get_state()[1].copy()
    first = iqm_intervals(values), probability_better(values["a"], values["b"])
    assert np.array_equal(np.random.get_state()[1], before)
    np.random.random(3)
    assert (iqm_intervals(values), probability_better(values["a"], values["b"])) == first
    listed = json.dumps({k: v.tolist() for k, v in values.items()})
    code = ("import pemj, json, numpy as np\n"
            "from pemj.presentation.statistics import iqm_intervals\n"
            f"print(json.dumps(iqm_intervals({{k: np.array(v) for k, v in {listed}.items()}})))")
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(other.stdout) == first[0]


def test_claim_verdicts_say_how_many_hold():
    from pemj.presentation.statistics import claim_verdict
    from pemj.presentation.statistics import comparison_verdict as _verdict

    assert _verdict(True, True) == "holds" and _verdict(True, False) == "direction only (not significant)"
    assert _verdict(False, False) == "not shown (wrong sign, not significant)"
    assert _verdict(False, True) == "does not hold"
    parts = [{"comparison": f"c{k}", "verdict": "holds"} for k in range(13)] + [
        {"comparison": "c13", "verdict": "direction only (not significant)"}]
    assert claim_verdict(parts) == "partly shown (13 of 14 comparisons hold; direction only: c13)"
    assert claim_verdict(parts[:13]) == "holds"
    assert claim_verdict(parts[:13], extreme=False) == "partly shown (13 of 13 comparisons hold; not the " \
        "extreme experiment)"
    wrong = parts[:2] + [{"comparison": "c2", "verdict": "does not hold"}]
    assert claim_verdict(wrong) == "does not hold (2 of 3 comparisons hold; does not hold: c2)"


def test_the_report_counts_the_papers_test_points_out_of_reach():
    from pemj.common.config import build_config
    from pemj.world.dataset import scan_test_points_mm

    points = scan_test_points_mm(build_config([], []).dataset)
    assert points.shape == (200, 2) and points.max() <= 785.0
    beyond = int(np.sum(np.any(points > 750.0, axis=1)))
    assert 0 < beyond < 200, "the v3 scan reaches 785 mm, the commands 750 mm: some test points lie beyond"


def test_the_scans_test_points_are_the_datasets(fake_dataset, small_dataset_config):
    from pemj.world.dataset import scan_test_points_mm

    assert np.array_equal(scan_test_points_mm(small_dataset_config), fake_dataset.grid_mm[fake_dataset.test_indices])


def test_a_grid_partly_rerun_with_the_evaluation_reports_the_runs_that_have_it(tmp_path):
    from test_report import _fake_run

    from pemj.presentation.report import build_report

    rng = np.random.default_rng(1)
    for name, level, samples in (("exp4", 60.0, 80), ("random_motor", 150.0, 400)):
        for seed in range(3):
            _fake_competence_run(tmp_path / name / f"seed{seed}", seed, level, samples, rng)
    _fake_run(tmp_path / "exp4" / "seed3", 3, 2.0, 1.0, rng)  # made before the evaluation
    text = build_report(tmp_path).read_text()
    assert "left out of this section: exp4 1 of 4." in text
    assert "| exp4 | 3 |" in text
