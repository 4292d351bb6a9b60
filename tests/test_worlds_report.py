"""``pemj report --worlds``: two worlds' grids side by side, typed through the CLI, and its bad input.

The fake runs move real worlds (the gantry's physics, no GL, and the look-up world's line), so that the
report's replay of their moves has something true to check; their MSE curves are made up, as in
tests/test_report.py, with known finals.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pemj.cli import main
from pemj.common.config import Config, config_from_dict, config_to_dict
from pemj.experiment.replay import fresh_world, replay_moves
from pemj.presentation.report import FINAL_WINDOW
from pemj.experiment.runlog import RunLog
from test_bad_input import _assert_refused, _run_cli, _tree
from test_report import PAPER_FACTORS

ITERATIONS = 300
MOVE_EVERY = 10
"""A new command every this many iterations; in between, the command repeats (a move of zero length)."""
CAPACITY = 20
"""A small memory, so that it fills within the fake runs."""
REFERENCE = {"forward_mean": 2.0, "inverse_mean": 0.2, "offline_forward": 0.4, "offline_inverse": 0.04}
TIMINGS = {"gantry": {"physics": 5.0, "rendering": 150.0, "training": 180.0, "evaluation": 6.0},
           "lookup": {"physics": 1.0, "rendering": 0.5, "training": 200.0, "evaluation": 9.0}}
GANTRY_FINALS = {"exp0": 1.0, "exp3": 2.2, "exp4": 0.5, "exp7": 1.5}
LOOKUP_FINALS = {"exp0": 1.8, "exp3": 2.3, "exp4": 0.6, "exp7": 1.5}
"""In the look-up world, exp0 ends above exp7: "experiments 0 and 4 beat experiment 7" fails there."""


def _world_run(folder, world, name, seed, final, rng, status="finished", rows=None, iterations=ITERATIONS):
    """A run folder of ``world`` whose moves are real (a new random command every :data:`MOVE_EVERY` iterations)
    and whose forward MSE goes linearly from 2 to ``final``, ``rows`` of its ``iterations`` written (default:
    all); returns its metrics as written."""
    rows = iterations if rows is None else rows
    config = config_to_dict(Config())
    for section, values in PAPER_FACTORS[name].items():
        config[section].update(values)
    config["sim"]["world"] = world
    config["memory"]["capacity"] = CAPACITY
    config["run"].update(iterations=iterations, seed=seed)
    log = RunLog(folder)
    log.create(config, {"seed": seed, "world": world, "reference": REFERENCE})
    log.open_metrics(0)
    moving = fresh_world(config_from_dict(config))
    forward = np.linspace(2.0, final, iterations) + rng.normal(0, 0.01, iterations)
    offered, previous, command = 0, np.zeros(2), np.zeros(2)
    written = {key: [] for key in ("forward_mse", "samples", "memory_size", "amplitude_mm")}
    for t in range(rows):
        if t % MOVE_EVERY == 0:
            command = rng.uniform(0.0, 0.4, 2)
        move = moving.move(command)
        positions = np.asarray(move.positions_mm)
        offered += len(positions)
        row = {"iteration": t, "forward_mse": forward[t], "inverse_mse": forward[t] / 10, "goal": 0,
               "random_command": 0, "command_x": command[0], "command_y": command[1],
               "position_x": positions[-1, 0] / 750.0, "position_y": positions[-1, 1] / 750.0,
               "samples": len(positions), "settled": move.settled,
               "path_mm": float(np.sum(np.linalg.norm(np.diff(positions, axis=0), axis=1))),
               "amplitude_mm": float(np.linalg.norm(command - previous) * 750.0),
               "memory_size": min(CAPACITY, int(0.01 * offered))}
        log.append_metrics(row)
        for key in written:
            written[key].append(row[key])
        previous = command.copy()
    moving.close()
    log.close()
    timings = TIMINGS[world]
    log.update_info(status=status, iterations_done=rows, timings_s=timings, timings_last_session_s=timings,
                    wall_s_last_session=sum(timings.values()) + 1.0)
    return {key: np.array(values) for key, values in written.items()}


@pytest.fixture(scope="module")
def grids(tmp_path_factory):
    """Gantry: exp0/3/4/7 × seeds 0–2. Look-up: seeds 0–1, exp0/seed2 still running, the other seed2 missing.
    Returns (root, the metrics written, by (world, experiment, seed))."""
    root = tmp_path_factory.mktemp("worlds")
    rng = np.random.default_rng(0)
    written = {}
    for world, finals, seeds in (("gantry", GANTRY_FINALS, 3), ("lookup", LOOKUP_FINALS, 2)):
        for name, final in finals.items():
            for seed in range(seeds):
                written[world, name, seed] = _world_run(root / world / name / f"seed{seed}", world, name, seed,
                                                        final + 0.02 * seed, rng)
    _world_run(root / "lookup" / "exp0" / "seed2", "lookup", "exp0", 2, 1.8, rng, status="running", rows=50)
    return root, written


def _report(root, out, *extra):
    return main(["report", "--worlds", f"gantry={root / 'gantry'}", f"lookup={root / 'lookup'}", "--out", str(out),
                 *extra])


def test_replay_makes_every_recorded_move_again(grids):
    root, _ = grids
    for world in ("gantry", "lookup"):
        log = RunLog(root / world / "exp4" / "seed1")
        replay = replay_moves(config_from_dict(log.read_config()), log.read_metrics())
        assert replay.matches.all()
        assert np.isfinite(replay.duration_s).all() == (world == "gantry")
    log = RunLog(root / "gantry" / "exp4" / "seed1")
    metrics = log.read_metrics()
    metrics["command_x"] = metrics["command_x"][::-1].copy()
    assert not replay_moves(config_from_dict(log.read_config()), metrics).matches.all()


def test_worlds_report_through_the_cli(grids, tmp_path, capsys):
    root, written = grids
    out = tmp_path / "report"
    assert _report(root, out, "--experiments", "exp0", "exp3", "exp4", "exp7", "--seeds", "3") == 0
    captured = capsys.readouterr()
    assert captured.out.strip() == str(out / "report.md")
    assert "replaying the moves of 12 gantry runs" in captured.err
    names = {"report.md", "report.json", "mse_forward.png", "mse_inverse.png", "samples_and_memory.png", "moves.png",
             "first_move.png", "time_per_run.png"}
    assert {path.name for path in out.iterdir()} == names
    assert all((out / name).stat().st_size > 10_000 for name in names if name.endswith(".png"))
    report = json.loads((out / "report.json").read_text())
    text = (out / "report.md").read_text()

    worlds = report["worlds"]
    assert worlds["gantry"]["seeds"] == {name: [0, 1, 2] for name in GANTRY_FINALS}
    assert worlds["lookup"]["seeds"] == {name: [0, 1] for name in LOOKUP_FINALS}
    assert worlds["gantry"]["missing"] == [] and worlds["lookup"]["sim_world"] == "lookup"
    assert worlds["lookup"]["missing"][0] == "exp0/seed2 (running, 50/300 iterations)"
    assert worlds["lookup"]["missing"][1:] == [f"{name}/seed2 (no run folder)" for name in ("exp3", "exp4", "exp7")]
    assert "| gantry | " in text and "| 12 | n = 3 | n = 3 | n = 3 | n = 3 |" in text
    assert "Left out of lookup (4): exp0/seed2 (running, 50/300 iterations), exp3/seed2 (no run folder)" in text
    assert report["config_differences"] == ['sim.world: "gantry" vs "lookup"']

    for world, seeds in (("gantry", 3), ("lookup", 2)):
        rows = report["moves"][world]["exp7"]
        for seed, row in zip(range(seeds), rows):
            metrics = written[world, "exp7", seed]
            assert row["samples_per_move"] == pytest.approx(metrics["samples"].mean())
            assert row["memory_full_at"] == np.flatnonzero(metrics["memory_size"] >= CAPACITY)[0]
            assert row["replay_mismatches"] == 0 and row["replayed_moves"] == ITERATIONS
            assert np.isfinite(row["duration_s_per_move"]) == (world == "gantry")
    gantry = report["moves"]["gantry"]["exp0"][0]
    assert gantry["duration_s_p95"] > 0.1, "a move across the workspace takes tenths of a second"
    assert gantry["moving_s_per_run"] == pytest.approx(ITERATIONS * gantry["duration_s_per_move"])

    test = next(row for row in report["world_tests"] if row["key"] == "forward_mse" and row["experiment"] == "exp0")
    paired = [written["lookup", "exp0", seed]["forward_mse"][-FINAL_WINDOW:].mean()
              - written["gantry", "exp0", seed]["forward_mse"][-FINAL_WINDOW:].mean() for seed in (0, 1)]
    assert test["n_a"] == 3 and test["n_b"] == 2 and test["n_paired"] == 2 and test["paired_seeds"] == [0, 1]
    assert test["difference"] == pytest.approx(np.mean(paired))
    assert all(row["p_holm"] >= row["p"] for row in report["world_tests"] if np.isfinite(row["p"]))

    verdicts = {world: {claim["claim"]: claim["verdict"] for claim in report["claims"][world]["claims"]}
                for world in ("gantry", "lookup")}
    beat_seven = "experiments 0 and 4 beat experiment 7 (fixed goals, fixed noise, greedy)"
    assert verdicts["gantry"]["experiment 4 (moving goals, adaptive noise, greedy 3 %) learns best"] == "holds"
    assert verdicts["gantry"][beat_seven] == "holds" and verdicts["lookup"][beat_seven].startswith("does not hold (")
    assert report["claims"]["gantry"]["pairs"] == 6
    assert "| experiment 2 performs like experiment 3, slightly better (paper §3) | not judged | not judged | " \
           "needs exp2 |" in text
    assert "among exp0, exp3, exp4, exp7 only; the paper's claim is over all eight experiments" in text
    assert "### In the lookup world" in text and "exp0 < exp7 (forward_mse)" in text
    assert "## Change over a run" in text and "| lookup | inverse | exp3 | 2 |" in text

    assert "| ref. (gantry / lookup) | predict the mean code | | | 2 / 2 | | |" in text
    assert "(lookup / gantry = 1.5)" in text
    assert report["time"]["lookup"]["exp4"][0]["loop_s"] == pytest.approx(sum(TIMINGS["lookup"].values()))

    import pemj

    assert pemj.build_worlds_report({"gantry": root / "gantry", "lookup": root / "lookup"}, out, experiments=["exp4"],
                                    seeds=2) == out / "report.md", "the API's report replaces the CLI's"
    again = json.loads((out / "report.json").read_text())
    assert again["experiments"] == ["exp4"] and again["worlds"]["lookup"]["missing"] == []
    assert again["claims"]["gantry"]["claims"] == [] and "No claim can be judged" in (out / "report.md").read_text()
    assert [path.name for path in tmp_path.iterdir()] == ["report"]


@pytest.fixture(scope="module")
def bad_folder(tmp_path_factory):
    """A working folder of grids that are wrong in one way each, and files that are no report folder.
    Built once: every command typed in it is refused, and the test checks that it stays as it was."""
    work = tmp_path_factory.mktemp("bad")
    rng = np.random.default_rng(1)
    _world_run(work / "unfinished" / "exp0" / "seed0", "lookup", "exp0", 0, 1.0, rng, status="running", rows=20)
    for name in ("exp0", "exp3"):
        _world_run(work / "two" / name / "seed0", "gantry", name, 0, 1.0, rng)
    _world_run(work / "mixed" / "exp0" / "seed0", "gantry", "exp0", 0, 1.0, rng)
    _world_run(work / "mixed" / "exp0" / "seed1", "lookup", "exp0", 1, 1.0, rng)
    _world_run(work / "short" / "exp0" / "seed0", "gantry", "exp0", 0, 1.0, rng, iterations=60)
    (work / "a_file").write_text("not a folder\n")
    (work / "taken").mkdir()
    (work / "taken" / "notes.txt").write_text("mine\n")
    return work


@pytest.fixture
def bad_grids(grids, bad_folder, monkeypatch):
    """(the fake grids' root, the bad working folder), the latter the current folder."""
    monkeypatch.chdir(bad_folder)
    return grids[0], bad_folder


GANTRY, LOOKUP = "gantry={root}/gantry", "lookup={root}/lookup"
BAD_WORLDS = [
    (["--worlds", "gantry=nowhere", LOOKUP, "--out", "r"], "nowhere is not a folder"),
    (["--worlds", GANTRY, "lookup=unfinished", "--out", "r"], "unfinished holds no finished run"),
    (["--worlds", "gantry=two", LOOKUP, "--out", "r"],
     "the worlds hold different experiments (exp4, exp7 only in lookup)"),
    (["--worlds", "gantry=two", LOOKUP, "--experiments", "exp0", "exp4", "--out", "r"],
     "gantry=two has no finished run of exp4"),
    (["--worlds", GANTRY, LOOKUP, "--experiments", "exp9", "--out", "r"], "holds no finished run of the chosen"),
    (["--worlds", GANTRY, "--out", "r"], "--worlds takes two NAME=GRID_DIR, not 1"),
    (["--worlds", GANTRY, "lookup", "--out", "r"], "--worlds takes NAME=GRID_DIR, not 'lookup'"),
    (["--worlds", GANTRY, "gantry={root}/lookup", "--out", "r"], "names both grids 'gantry'"),
    (["--worlds", "lookup={root}/gantry", "gantry={root}/lookup", "--out", "r"], "its runs ran in the gantry world"),
    (["--worlds", "mixed=mixed", LOOKUP, "--out", "r"], "holds runs of the gantry and the lookup worlds"),
    (["--worlds", "gantry=short", LOOKUP, "--experiments", "exp0", "--out", "r"],
     "the exp0 runs have 60 iterations in gantry and 300 in lookup"),
    (["--worlds", GANTRY, LOOKUP], "--worlds needs --out DIR"),
    (["--worlds", GANTRY, LOOKUP, "--out", "a_file"], "--out a_file is a file"),
    (["--worlds", GANTRY, LOOKUP, "--out", "a_file/r"], "--out a_file/r lies under a_file, which is a file"),
    (["{root}/gantry", "--out", "a_file/r"], "--out a_file/r lies under a_file, which is a file"),
    (["--worlds", GANTRY, LOOKUP, "--out", "taken"], "--out taken holds other files"),
    (["--worlds", GANTRY, LOOKUP, "--out", "{root}/gantry/report"], "lies in the grid folder of --worlds gantry"),
    (["--worlds", GANTRY, LOOKUP, "--seeds", "0", "--out", "r"], "--seeds must be at least 1"),
    (["--worlds", GANTRY, LOOKUP, "--experiments", "exp0", "exp0", "--out", "r"], "names an experiment twice"),
    (["{root}/gantry", "--worlds", GANTRY, LOOKUP, "--out", "r"], "pass GRID_DIR or --worlds, not both"),
    ([], "pass GRID_DIR (a grid's report) or --worlds"),
    (["{root}/gantry", "--seeds", "2"], "--seeds goes with --worlds"),
    (["{root}/gantry", "--out", "taken"], "--out taken holds other files"),
]


@pytest.mark.parametrize("argv, message", BAD_WORLDS)
def test_bad_worlds_input_is_refused(bad_grids, capsys, argv, message):
    root, work = bad_grids
    before, grids_before = _tree(work), _tree(root)
    status, err = _run_cli(["report", *(arg.format(root=root) for arg in argv)], capsys)
    _assert_refused(status, err, message.format(root=root), work, before)
    assert _tree(root) == grids_before
