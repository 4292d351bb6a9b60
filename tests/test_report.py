"""The report is built from run folders alone: statistics, claims and files."""

import json
import shutil

import numpy as np
import pytest

from pemj.common.config import Config, config_to_dict
from pemj.common.errors import PemjError
from pemj.presentation import report
from pemj.presentation.report import (build_report, describe_config, holm, load_grid, mean_and_halfwidth, spread_1d,
                                      visited_fraction)
from pemj.experiment.runlog import RunLog

ITERATIONS = 300


def _fake_run(folder, seed, start, end, noise_rng, reach=1.0, overrides=None):
    """A finished run folder whose forward MSE goes linearly from start to end, and whose carriage
    ends its moves uniformly in [0, reach]²; ``overrides``: {section: {key: value}} of its config."""
    config = config_to_dict(Config())
    for section, values in (overrides or {}).items():
        config[section].update(values)
    config["run"]["iterations"] = ITERATIONS
    config["run"]["seed"] = seed
    log = RunLog(folder)
    log.create(config, {"seed": seed})
    log.open_metrics(0)
    forward = np.linspace(start, end, ITERATIONS) + noise_rng.normal(0, 0.01, ITERATIONS)
    positions = noise_rng.uniform(0.0, reach, (ITERATIONS, 2))
    for t in range(ITERATIONS):
        log.append_metrics({"iteration": t, "forward_mse": forward[t], "inverse_mse": forward[t] / 10, "goal": 0,
                            "position_x": positions[t, 0], "position_y": positions[t, 1],
                            "look_x_mm": positions[t, 0] * 750.0, "look_y_mm": positions[t, 1] * 750.0})
    log.close()
    log.update_info(status="finished", iterations_done=ITERATIONS)


@pytest.fixture
def grid(tmp_path):
    rng = np.random.default_rng(0)
    finals = {"exp0": 1.0, "exp3": 2.2, "exp4": 0.5, "exp7": 1.5}
    for name, final in finals.items():
        for seed in range(4):
            _fake_run(tmp_path / name / f"seed{seed}", seed, 2.0, final + 0.02 * seed, rng, reach=0.5 / final)
    return tmp_path


def test_holm_matches_hand_computation():
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])


def test_confidence_halfwidth_of_known_samples():
    mean, half = mean_and_halfwidth(np.array([1.0, 2.0, 3.0]))
    assert mean == pytest.approx(2.0)
    assert half == pytest.approx(4.302653 * 1.0 / np.sqrt(3), rel=1e-5)


def test_report_judges_claims_from_folders(grid):
    markdown = build_report(grid)
    text = markdown.read_text()
    assert (grid / "report" / "mse_forward.png").stat().st_size > 10_000
    assert (grid / "report" / "exp4.png").is_file()
    assert "experiment 4 (moving goals, adaptive noise, greedy 3 %) learns best**: holds" in text
    assert "experiments 0 and 4 beat experiment 7" in text
    assert "learns slowest; its forward MSE may even rise**: holds" in text
    assert "| 1 | exp4 |" in text


def test_report_says_when_a_claim_fails(tmp_path):
    rng = np.random.default_rng(1)
    for name, final in {"exp0": 1.0, "exp4": 1.8, "exp7": 1.4, "exp3": 0.3}.items():
        for seed in range(3):
            _fake_run(tmp_path / name / f"seed{seed}", seed, 2.0, final, rng)
    text = build_report(tmp_path).read_text()
    assert "learns best**: does not hold" in text
    assert "may even rise**: does not hold" in text


def test_unfinished_runs_are_left_out_and_named(grid):
    log = RunLog(grid / "exp0" / "seed3")
    log.update_info(status="running")
    experiments, left_out = load_grid(grid)
    assert len(experiments["exp0"].seeds) == 3
    assert left_out and "exp0/seed3" in left_out[0]


def test_empty_folder_is_a_one_line_error(tmp_path):
    with pytest.raises(PemjError, match="no finished run"):
        build_report(tmp_path)


def test_visited_fraction_counts_cells():
    assert visited_fraction(np.array([0.05, 0.06, 0.95]), np.array([0.05, 0.07, 0.95])) == pytest.approx(0.02)
    assert visited_fraction(np.array([1.04, np.nan]), np.array([1.0, 0.5])) == pytest.approx(0.01)
    grid = (np.arange(10) + 0.5) / 10
    x, y = np.meshgrid(grid, grid)
    assert visited_fraction(x.ravel(), y.ravel()) == pytest.approx(1.0)


def test_report_measures_exploration(grid):
    import json

    build_report(grid)
    exploration = json.loads((grid / "report" / "report.json").read_text())["exploration"]
    rows = {row["experiment"]: row for row in exploration["rows"]}
    assert rows["exp4"]["whole_run"] > 0.85
    assert rows["exp3"]["whole_run"] < 0.3
    assert exploration["spearman_rho"] < -0.8 and exploration["runs"] == 16
    text = (grid / "report" / "report.md").read_text()
    assert "## Exploration" in text and "Spearman" in text
    assert sorted(p.name for p in grid.iterdir()) == ["exp0", "exp3", "exp4", "exp7", "report"]


def test_report_tests_whether_mse_falls_or_rises(grid):
    import json

    build_report(grid)
    changes = json.loads((grid / "report" / "report.json").read_text())["changes"]["forward_mse"]
    rows = {row["experiment"]: row for row in changes}
    assert rows["exp3"]["change"] > 0 and rows["exp3"]["rising_runs"] == 4
    from pemj.presentation.report import FINAL_WINDOW, INITIAL_WINDOW

    mean_end = 0.5 + 0.02 * 1.5
    final_t, initial_t = ITERATIONS - (FINAL_WINDOW + 1) / 2, (INITIAL_WINDOW - 1) / 2
    expected = (mean_end - 2.0) * (final_t - initial_t) / (ITERATIONS - 1)
    assert rows["exp4"]["change"] == pytest.approx(expected, abs=0.01) and rows["exp4"]["p_holm"] < 0.05
    assert all(row["p_holm"] >= row["p"] for row in changes)
    assert "## Change over a run, forward MSE" in (grid / "report" / "report.md").read_text()


def test_exploration_leaves_random_command_endpoints_out(tmp_path):
    """Aimed moves stay in one corner cell; random commands go everywhere: only the latter column sees them."""
    config = config_to_dict(Config())
    config["run"]["iterations"] = ITERATIONS
    rng = np.random.default_rng(1)
    for name in ("exp4", "exp7"):
        log = RunLog(tmp_path / name / "seed0")
        log.create(config, {"seed": 0, "reference": {"forward_mean": 2.0, "offline_forward": 0.5,
                                                      "inverse_mean": 0.2, "code_pair_distance": 1.5}})
        log.open_metrics(0)
        for t in range(ITERATIONS):
            random_command = t % 2 == 1
            x, y = rng.uniform(0, 1, 2) if random_command else rng.uniform(0, 0.09, 2)
            log.append_metrics({"iteration": t, "forward_mse": 1.0, "inverse_mse": 0.1, "goal": t // 60,
                                "random_command": random_command, "position_x": x, "position_y": y,
                                "look_x_mm": x * 750.0, "look_y_mm": y * 750.0,
                                "sigma": 0.01, "mse_updated": t % 40 == 0, "buffer_size": 10})
        log.close()
        log.update_info(status="finished", iterations_done=ITERATIONS, memory_far_share=0.25)
    build_report(tmp_path)
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    row = {r["experiment"]: r for r in report["exploration"]["rows"]}["exp4"]
    assert row["whole_run"] == pytest.approx(0.01)
    assert row["whole_run_with_random"] > 0.5
    assert report["references"]["forward_mean"] == pytest.approx(2.0)
    assert report["summaries"]["exp4"][0]["memory_far_share"] == pytest.approx(0.25)
    assert report["summaries"]["exp4"][0]["sigma_at_min"] == pytest.approx(1.0)
    text = (tmp_path / "report" / "report.md").read_text()
    assert "| ref. | predict the mean code | | | 2 | | 1 |" in text
    assert "| ref. | offline F, uniform memory | | | 0.5 | | 0.25 |" in text
    assert "| 1 | exp4 | 1 | 1 | 1 | ± n/a | 0.5 |" in text
    assert "## Memory, noise, buffer size and goal switching" in text


def test_hedges_g_of_known_groups():
    from pemj.presentation.report import hedges_g

    x, y = np.array([1.0, 2.0, 3.0]), np.array([3.0, 4.0, 5.0])
    assert hedges_g(x, y) == pytest.approx(-2.0 * (1 - 3 / (4 * 6 - 9)))
    assert np.isnan(hedges_g(np.array([1.0]), y)) and np.isnan(hedges_g(np.ones(3), np.ones(3)))


def test_a_claim_reads_the_effect_size_in_its_own_direction(grid):
    report = json.loads((build_report(grid).parent / "report.json").read_text())
    for claim in report["claims"]:
        for part in claim["details"]:
            assert np.sign(part["hedges_g"]) == np.sign(part["difference"]), part


PAPER_FACTORS = {
    "exp0": {}, "exp3": {"goals": {"fixed": True}, "monitor": {"fixed_noise": True}},
    "exp4": {"run": {"greedy_probability": 0.03}},
    "exp7": {"goals": {"fixed": True}, "monitor": {"fixed_noise": True}, "run": {"greedy_probability": 0.03}},
}


def test_describe_config_names_the_papers_three_factors():
    assert describe_config(config_to_dict(Config())) == "moving goals, adaptive σ, 0 % greedy"
    config = config_to_dict(Config())
    for section, values in PAPER_FACTORS["exp7"].items():
        config[section].update(values)
    assert describe_config(config) == "fixed goals, fixed σ = 0.05, 3 % greedy"


def test_spread_1d_keeps_order_and_gap():
    values = np.array([1.0, 1.01, 0.99, 3.0, 1.0])
    placed = spread_1d(values, 0.1)
    order = np.argsort(values, kind="stable")
    assert np.all(np.diff(placed[order]) >= 0.1 - 1e-12)
    assert placed[3] == pytest.approx(3.0) and abs(placed[[0, 1, 2, 4]].mean() - 1.0) < 0.02


def test_report_figures_say_what_each_experiment_is(tmp_path, monkeypatch):
    kept = []
    save = report._save
    monkeypatch.setattr(report, "_save", lambda figure, path: kept.append((path.name, figure)) or save(figure, path))
    rng = np.random.default_rng(2)
    finals = {"exp0": 1.0, "exp3": 6.0, "exp4": 0.9, "exp7": 1.1}
    for name, final in finals.items():
        for seed in range(3):
            _fake_run(tmp_path / name / f"seed{seed}", seed, 3.0, final + 0.01 * seed, rng,
                      overrides=PAPER_FACTORS[name])
    build_report(tmp_path)
    figures = dict(kept)
    overview = figures["mse_forward.png"]
    legend = [text.get_text() for text in overview.axes[0].get_legend().get_texts()]
    assert "exp4: moving goals, adaptive σ, 3 % greedy (n=3)" in legend
    assert "exp3: fixed goals, fixed σ = 0.05, 0 % greedy (n=3)" in legend
    zoom = overview.axes[1]
    bottom, top = zoom.get_ylim()
    exp7_at_half = 3.0 - (3.0 - 1.1) / 2     # the zoom starts half-way, where exp7 is highest
    assert 0.8 < bottom < 0.9 and exp7_at_half < top < 2.5, "the zoom fits exp0, exp4, exp7, not exp3 far above"
    assert "exp3 lie above" in zoom.get_title()
    assert {text.get_text() for text in zoom.texts} == {"exp0", "exp4", "exp7"}
    per_experiment = figures["exp7.png"]
    assert per_experiment.get_suptitle().startswith("exp7: fixed goals, fixed σ = 0.05, 3 % greedy")
    last = per_experiment.axes[1]
    assert last.get_xlim()[0] > ITERATIONS - report.FINAL_WINDOW - 10, "the right panel zooms on the final window"


def test_pemj_report_prints_its_stages_and_the_verdicts_and_says_what_direction_only_means(grid, capsys):
    from pemj.cli import main

    assert main(["report", str(grid)]) == 0
    captured = capsys.readouterr()
    assert captured.out.strip() == str(grid / "report" / "report.md")
    err = captured.err.splitlines()
    stages = [line for line in err if line.startswith("pemj report: ")]
    assert stages[0] == f"pemj report: read the finished runs of {grid}: 16 runs in 4 experiments; drawing the figures"
    assert any("testing the experiments pairwise" in line for line in stages)
    verdicts = [line for line in stages if "comparisons hold" in line]
    assert len(verdicts) == 3 and any("learns best: holds (" in line for line in verdicts)
    text = (grid / "report" / "report.md").read_text()
    assert "**direction only** when the sign is the claimed one but p(Holm) ≥ α" in text


def test_pemj_report_against_the_papers_grid_judges_its_conclusion_against_each_baseline(grid, tmp_path, capsys):
    from pemj.cli import main

    rng = np.random.default_rng(2)
    baselines = tmp_path.parent / f"{tmp_path.name}-baselines"
    for name, final in {"random_goal": 1.9, "learning_progress": 0.7}.items():
        for seed in range(3):  # seeds 0-2 only: the paper's grid is read on these seeds
            _fake_run(baselines / name / f"seed{seed}", seed, 2.0, final + 0.02 * seed, rng)
    assert main(["report", str(baselines), "--against", str(grid)]) == 0
    err = capsys.readouterr().err
    assert f"read the finished runs of {baselines} and {grid}: 15 runs in 5 experiments" in err
    text = (baselines / "report" / "report.md").read_text()
    assert "## The paper's conclusion against the field's baselines" in text
    assert "## The paper's claims" not in text and "exp3" not in text
    assert f"The paper's own claims are judged in {grid / 'report'}." in text and "{" not in text
    assert "**exp4 beats the baseline random_goal**: holds" in text
    assert "**exp0 beats the baseline random_goal**: holds" in text
    assert "**exp4 beats the baseline learning_progress**: holds" in text
    assert "**exp0 beats the baseline learning_progress**: does not hold" in text
    claims = json.loads((baselines / "report" / "report.json").read_text())["claims"]
    assert len(claims) == 4 and all(len(claim["details"]) == 2 for claim in claims)
    assert "exp0 beats the baseline learning_progress: does not hold (0 of 2 comparisons hold" in err


def test_report_against_a_grid_under_way_judges_what_is_complete_and_names_what_it_left_out(tmp_path, capsys):
    """A body grid still running (exp4 finished on every seed, exp0 and exp7 not): the baselines meet exp4 alone,
    and the report says which of the paper's experiments it left out and the seeds they lack."""
    from pemj.cli import main

    rng = np.random.default_rng(7)
    paper = tmp_path / "paper"
    for seed in range(3):
        _fake_run(paper / "exp4" / f"seed{seed}", seed, 2.0, 0.5, rng)
    _fake_run(paper / "exp0" / "seed0", 0, 2.0, 1.0, rng)
    baselines = tmp_path / "baselines"
    for seed in range(3):
        _fake_run(baselines / "random_motor" / f"seed{seed}", seed, 2.0, 1.5, rng)
    assert main(["report", str(baselines), "--against", str(paper)]) == 0
    err = capsys.readouterr().err
    assert f"read the finished runs of {baselines} and {paper}: 6 runs in 2 experiments (2 left out" in err
    text = (baselines / "report" / "report.md").read_text()
    assert "left out: paper/exp0 (lacks seeds 1,2), paper/exp7 (lacks seeds 0,1,2)." in text
    assert f"meets exp4 of {paper} on the same seeds" in text and "stand-in" not in text
    assert "**exp4 beats the baseline random_motor**: holds" in text and "exp0 beats" not in text
    shutil.rmtree(paper / "exp4" / "seed2")
    assert main(["report", str(baselines), "--against", str(paper), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "has neither exp4 nor exp0 finished on every seed" in err
    assert "exp4 lacks seeds [2] of the baselines' [0, 1, 2]" in err and not (tmp_path / "r").exists()


def test_report_against_refuses_a_grid_without_the_papers_runs_or_with_the_same_names(grid, tmp_path, capsys):
    from pemj.cli import main

    rng = np.random.default_rng(3)
    _fake_run(tmp_path / "b" / "random_goal" / "seed7", 7, 2.0, 1.0, rng)
    assert main(["report", str(tmp_path / "b"), "--against", str(grid)]) == 2
    assert "holds no finished run of the chosen experiments and seeds" in capsys.readouterr().err
    _fake_run(tmp_path / "c" / "exp4" / "seed0", 0, 2.0, 1.0, rng)
    assert main(["report", str(tmp_path / "c"), "--against", str(grid)]) == 2
    assert "exp4 is in both" in capsys.readouterr().err


def test_the_headline_names_each_claims_comparisons_and_the_report_says_who_ends_above_the_mean(grid):
    text = build_report(grid).read_text()
    headline = text.split("## Headline", 1)[1].split("\n## ", 1)[0]
    assert ("- **experiment 4 (moving goals, adaptive noise, greedy 3 %) learns best: holds.** 6 of 6 comparisons "
            "hold. holds: exp4 < exp0") in headline
    assert "*Direction only* means the difference has the claimed sign, but after the Holm correction" in headline
    assert "## Against predicting the mean" in text  # the fake runs record no reference levels: no lines


def test_pemj_report_beside_another_grid_gives_its_verdicts_claim_by_claim(grid, tmp_path, capsys):
    from pemj.cli import main

    rng = np.random.default_rng(4)
    other = tmp_path.parent / f"{tmp_path.name}-other"
    for name, final in {"exp0": 1.0, "exp4": 1.8, "exp7": 1.4, "exp3": 0.3}.items():
        for seed in range(3):
            _fake_run(other / name / f"seed{seed}", seed, 2.0, final, rng)
    assert main(["report", str(grid), "--beside", f"v2={other}"]) == 2
    assert f"run pemj report {other} first" in capsys.readouterr().err
    assert not (grid / "report").exists(), "a refusal writes nothing"
    assert main(["report", str(other)]) == 0
    assert main(["report", str(grid), "--beside", f"v2={other}"]) == 0
    text = (grid / "report" / "report.md").read_text()
    assert f"## Verdicts beside v2 ({other})" in text
    assert ("| **experiment 4 (moving goals, adaptive noise, greedy 3 %) learns best** | **holds** | "
            "**does not hold** (≠) |") in text
    moved = text.split("Claims whose verdict moved: ", 1)[1].split("\n", 1)[0]
    assert "experiment 4 (moving goals, adaptive noise, greedy 3 %) learns best (v2)" in moved
    row = next(line for line in text.splitlines() if line.startswith("| exp4 < exp0 (forward_mse) | holds"))
    assert row.endswith("(≠) |"), "a comparison whose verdict moved is marked too"
    parts = text.split("Comparisons whose verdict moved (the other grid's verdict in brackets): ", 1)[1]
    assert "exp4 < exp0 (forward_mse) (v2: does not hold)" in parts.split("\n", 1)[0]
    assert main(["report", str(grid), "--beside", "v2"]) == 2
    assert "--beside takes NAME=GRID_DIR" in capsys.readouterr().err


def test_a_run_that_pursues_no_goal_counts_every_move_as_its_exploration(tmp_path):
    """Random motor babbling (every command uniform, no goal): its moves are its exploration, so the report counts
    them all instead of leaving every random command out (which would leave nothing)."""
    rng = np.random.default_rng(5)
    folder = tmp_path / "random_motor" / "seed0"
    config = config_to_dict(Config())
    config["run"]["iterations"] = ITERATIONS
    log = RunLog(folder)
    log.create(config, {"seed": 0})
    log.open_metrics(0)
    for t in range(ITERATIONS):
        x, y = rng.uniform(0.0, 1.0, 2)
        log.append_metrics({"iteration": t, "forward_mse": 1.0, "inverse_mse": 0.1, "goal": None,
                            "random_command": True, "position_x": x, "position_y": y,
                            "look_x_mm": x * 750.0, "look_y_mm": y * 750.0})
    log.close()
    log.update_info(status="finished", iterations_done=ITERATIONS)
    experiments, _ = load_grid(tmp_path)
    whole = experiments["random_motor"].coverage["whole_run"][0]
    assert whole == experiments["random_motor"].coverage["whole_run_with_random"][0] > 0.5
    assert np.isnan(experiments["random_motor"].summaries[0]["switches_per_1000"])


def test_memory_coverage_is_left_out_for_a_body_other_than_the_gantry(tmp_path):
    """An arm's run measures its memory coverage between 7-D commands (motor units, not the desk): the report gives
    NaN for it and says why, and keeps the figure of a gantry run (which names x and y, or no motors at all)."""
    from pemj.presentation.report import _summary_lines

    rng = np.random.default_rng(8)
    for name, motors in {"gantry": ["x", "y"], "arm": [f"j{i}" for i in range(1, 8)]}.items():
        folder = tmp_path / name / "seed0"
        _fake_run(folder, 0, 2.0, 1.0, rng)
        RunLog(folder).update_info(motor_names=motors, memory_far_share=0.25 if name == "gantry" else 1.0)
    experiments, _ = load_grid(tmp_path)
    assert experiments["gantry"].summaries[0]["memory_far_share"] == 0.25
    assert np.isnan(experiments["arm"].summaries[0]["memory_far_share"])
    lines = _summary_lines(experiments)
    assert "or ran on another body than the gantry with a loop that measured it in motor units" in lines[3]
    RunLog(tmp_path / "arm" / "seed0").update_info(memory_far_space="look_mm", memory_far_share=0.5)
    assert load_grid(tmp_path)[0]["arm"].summaries[0]["memory_far_share"] == 0.5
    RunLog(tmp_path / "arm" / "seed0").update_info(memory_far_share=None)  # a look point the run could not know
    assert np.isnan(load_grid(tmp_path)[0]["arm"].summaries[0]["memory_far_share"])
    assert next(line for line in lines if line.startswith("| arm |")).split(" | ")[2] == "n/a"


def test_report_against_refuses_baselines_of_another_world_or_on_seeds_the_paper_grid_lacks(grid, tmp_path, capsys):
    from pemj.cli import main

    rng = np.random.default_rng(6)
    other_world = tmp_path.parent / f"{tmp_path.name}-v2"
    _fake_run(other_world / "random_goal" / "seed0", 0, 2.0, 1.0, rng, overrides={"sim": {"scene": "scene_wide.xml"}})
    assert main(["report", str(other_world), "--against", str(grid)]) == 2
    err = capsys.readouterr().err
    assert "ran in another world or loop" in err and "sim.scene" in err and err.count("\n") == 1
    more_seeds = tmp_path.parent / f"{tmp_path.name}-more"
    for seed in (0, 5):
        _fake_run(more_seeds / "random_goal" / f"seed{seed}", seed, 2.0, 1.0, rng)
    assert main(["report", str(more_seeds), "--against", str(grid)]) == 2
    assert "lacks seeds [5] of the baselines' [0, 5]" in capsys.readouterr().err
    assert not (more_seeds / "report").exists() and not (other_world / "report").exists()


def test_report_beside_a_damaged_report_is_one_line_and_writes_nothing(grid, tmp_path, capsys):
    from pemj.cli import main

    damaged = tmp_path.parent / f"{tmp_path.name}-damaged"
    (damaged / "report").mkdir(parents=True)
    (damaged / "report" / "report.json").write_text("{not json")
    assert main(["report", str(grid), "--beside", f"v2={damaged}"]) == 2
    err = capsys.readouterr().err
    assert "is not a pemj report" in err and err.count("\n") == 1
    assert not (grid / "report").exists() and not list(grid.glob(".report*"))


def test_a_report_of_some_experiments_into_its_own_folder_stands_beside_another_body(grid, tmp_path, capsys):
    """The bodies run exp0, exp3, exp4 and exp7 (docs/bodies.md): the gantry's grid is reported on those four alone
    (--experiments, into --out), and a body's report sets its verdicts beside that report folder (--beside)."""
    from pemj.cli import main

    rng = np.random.default_rng(6)
    body = tmp_path.parent / f"{tmp_path.name}-arm"
    for name, final in {"exp0": 1.0, "exp4": 0.6, "exp7": 1.4, "exp3": 1.9}.items():
        for seed in range(3):
            _fake_run(body / name / f"seed{seed}", seed, 2.0, final, rng)
    four = tmp_path.parent / f"{tmp_path.name}-gantry-four"
    assert main(["report", str(grid), "--experiments", "exp0", "exp4", "--out", str(four)]) == 0
    summary = json.loads((four / "report.json").read_text())
    assert {row["experiment"] for row in summary["tables"]["forward_mse"]} == {"exp0", "exp4"}
    assert not (grid / "report").exists(), "--out writes there, not into the grid"
    assert main(["report", str(body), "--beside", f"gantry={four}"]) == 0
    text = (body / "report" / "report.md").read_text()
    assert f"## Verdicts beside gantry ({four})" in text
    taken = tmp_path.parent / f"{tmp_path.name}-taken"
    taken.mkdir()
    (taken / "notes.txt").write_text("mine")
    assert main(["report", str(grid), "--out", str(taken)]) == 2
    assert "holds other files" in capsys.readouterr().err
    assert (taken / "notes.txt").read_text() == "mine"
    nested = tmp_path.parent / f"{tmp_path.name}-new" / "reports" / "four"  # folders that do not exist yet
    assert main(["report", str(grid), "--experiments", "exp0", "exp4", "--out", str(nested)]) == 0
    assert (nested / "report.md").is_file()


def test_a_report_of_short_runs_says_its_windows_overlap():
    """Runs shorter than the initial and final windows together (a 40-iteration smoke grid, a 200-iteration
    example) have a final MSE that overlaps their initial one: the report says so instead of reading "0 ± 0"
    changes as a result."""
    from pemj.presentation.report import FINAL_WINDOW, INITIAL_WINDOW, Experiment, short_runs_note

    def runs(length):
        return {"exp0": Experiment("exp0", [0, 1], {"forward_mse": np.ones((2, length))})}

    assert short_runs_note(runs(INITIAL_WINDOW + FINAL_WINDOW)) == ""
    note = short_runs_note(runs(40))
    assert note.startswith(" **These runs are short**: the shortest has 40 iterations, fewer than the "
                           f"{INITIAL_WINDOW} + {FINAL_WINDOW}") and "its last 40" in note
