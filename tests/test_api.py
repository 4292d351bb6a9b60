"""The Python API: configs with overrides, runs and their metrics, the goal-selection extension point, grids."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import pemj
from pemj import api
from pemj.common.config import Config, build_config, config_to_dict
from pemj.common.errors import PemjError
from pemj.motivation.monitor import GoalSelector
from pemj.experiment.runlog import METRIC_COLUMNS, RunLog

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "tiny.yaml")
ITERATIONS = 12


class ConstantGoal:
    """A goal-selection rule that always pursues goal 4 and counts its calls (its checkpointed state)."""

    def __init__(self, n_goals, monitor, rng):
        self.calls = 0

    def select(self, slopes):
        assert slopes.shape == (9,)
        self.calls += 1
        return 4

    def state(self):
        return {"calls": self.calls}

    def restore(self, state):
        self.calls = int(state["calls"])


def test_make_config_takes_files_and_overrides_as_a_mapping_or_set_strings():
    expected = build_config([TINY], ["goals.fixed=true", "models.epsilon=1.0e-08", "models.forward_hidden=[16, 8]",
                                     "sim.scene=scene.xml"])
    mapping = {"goals.fixed": True, "models.epsilon": 1e-8, "models.forward_hidden": (16, 8),
               "sim.scene": Path("scene.xml")}
    assert pemj.make_config(TINY, overrides=mapping) == expected
    assert api.make_config(TINY, overrides=["goals.fixed=true", "models.epsilon=1.0e-08",
                                            "models.forward_hidden=[16, 8]", "sim.scene=scene.xml"]) == expected
    assert api.make_config(overrides={"monitor": {"min_dwell": 7}}).monitor.min_dwell == 7
    assert api.make_config(overrides={"run.seed": np.int64(3)}).run.seed == 3
    assert api.make_config() == build_config()


@pytest.mark.parametrize("overrides, message", [
    ({"run.iteration": 3}, "unknown key 'run.iteration'"),
    ({"run.iterations": -1}, "run.iterations must be positive"),
    ({"goals.fixed": "yes please"}, "goals.fixed .* must be true or false"),
])
def test_bad_overrides_are_the_clis_one_line_errors(overrides, message):
    with pytest.raises(PemjError, match=message) as error:
        api.make_config(overrides=overrides)
    assert "\n" not in str(error.value)


def test_the_api_is_reachable_from_the_package_without_importing_it_eagerly():
    code = "import sys, pemj; assert 'pemj.api' not in sys.modules; pemj.make_config; assert 'pemj.api' in sys.modules"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120).returncode == 0
    with pytest.raises(AttributeError, match="no attribute 'no_such_function'"):
        pemj.no_such_function  # noqa: B018


def _finished_run(folder):
    log = RunLog(folder)
    log.create({"run": {"iterations": 2}, "goals": {"grid": 3}}, {"seed": 0})
    log.open_metrics(0)
    for t in range(2):
        log.append_metrics({"iteration": t, "forward_mse": 1.0 - t / 10, "goal": t})
    log.close()
    log.update_info(status="finished", iterations_done=2)
    return folder


def test_load_metrics_gives_a_dataframe_where_pandas_is_installed_and_arrays_otherwise(tmp_path, monkeypatch):
    folder = _finished_run(tmp_path / "run")
    columns = api.load_metrics(folder, as_frame=False)
    assert list(columns) == list(METRIC_COLUMNS) and np.array_equal(columns["forward_mse"], [1.0, 0.9])
    monkeypatch.setitem(sys.modules, "pandas", None)
    assert isinstance(api.load_metrics(folder), dict)
    with pytest.raises(PemjError, match=r"pip install 'pemj\[pandas\]'"):
        api.load_metrics(folder, as_frame=True)
    monkeypatch.undo()
    pandas = pytest.importorskip("pandas")
    frame = api.load_metrics(folder)
    assert isinstance(frame, pandas.DataFrame) and list(frame.columns) == list(METRIC_COLUMNS[1:])
    assert frame.index.name == "iteration" and frame.index.tolist() == [0, 1]
    assert frame["goal"].tolist() == [0, 1]


def test_load_metrics_gives_counts_as_ints_flags_as_bools_and_the_per_goal_columns_in_long_form(tmp_path):
    pandas = pytest.importorskip("pandas")
    folder = tmp_path / "run"
    log = RunLog(folder)
    log.create(config_to_dict(Config()), {})
    log.open_metrics(keep_rows=0)
    row = {name: 0.5 for name in METRIC_COLUMNS}
    for t in range(3):
        log.append_metrics({**row, "iteration": t, "goal": t % 2, "random_command": t == 1, "settled": 1,
                            "mse_updated": 0, "samples": 80 + t, "memory_size": 10 * t, "buffer_size": 10,
                            "goal_error": None if t == 1 else 0.25,
                            **{f"buffer_goal_{g}": g for g in range(9)},
                            **{f"slope_goal_{g}": g / 10 for g in range(9)}})
    log.close()
    frame = api.load_metrics(folder)
    for name in ("goal", "samples", "memory_size", "buffer_size", "buffer_goal_3"):
        assert frame[name].dtype == np.int64, name
    for name in ("random_command", "settled", "mse_updated"):
        assert frame[name].dtype == bool, name
    assert frame["random_command"].tolist() == [False, True, False] and np.isnan(frame["goal_error"][1])
    assert frame["forward_mse"].dtype == np.float64 and frame.index.tolist() == [0, 1, 2]
    long = api.load_metrics(folder, per_goal="long")
    assert list(long.index.names) == ["iteration", "goal"] and len(long) == 3 * 9
    assert long.loc[(2, 3), "buffer"] == 3 and long.loc[(2, 3), "slope"] == pytest.approx(0.3)
    assert isinstance(long, pandas.DataFrame) and long["buffer"].dtype == np.int64
    with pytest.raises(PemjError, match="per_goal must be 'wide' or 'long'"):
        api.load_metrics(folder, per_goal="tall")


def test_load_grid_metrics_stacks_the_finished_runs_and_names_an_empty_grid(tmp_path):
    _finished_run(tmp_path / "exp0" / "seed0")
    _finished_run(tmp_path / "exp1" / "seed0")
    unfinished = RunLog(tmp_path / "exp1" / "seed1")
    unfinished.create({"run": {"iterations": 2}, "goals": {"grid": 3}}, {"seed": 1})
    table = api.load_grid_metrics(tmp_path, as_frame=False)
    assert list(table["experiment"]) == ["exp0", "exp0", "exp1", "exp1"] and list(table["seed"]) == [0, 0, 0, 0]
    with pytest.raises(PemjError, match="holds no finished run"):
        api.load_grid_metrics(tmp_path / "exp0", as_frame=False)
    with pytest.raises(PemjError, match="is not a folder"):
        api.load_grid_metrics(tmp_path / "nothing")


@pytest.mark.gl
@pytest.mark.slow
def test_run_experiment_with_the_default_rule_equals_the_cli_run(tmp_path, tiny_cache):
    from pemj.experiment.loop import start_run

    config = api.make_config(TINY, overrides={"run.iterations": ITERATIONS})
    run = api.run_experiment(config, tmp_path / "api", goal_selector=GoalSelector, plots=False, as_frame=False)
    start_run(config, tmp_path / "loop")
    assert (tmp_path / "api" / "metrics.csv").read_bytes() == (tmp_path / "loop" / "metrics.csv").read_bytes()
    assert "goal_selector" not in run.info and run.info["status"] == "finished"
    assert run.folder == tmp_path / "api" and len(run.metrics["forward_mse"]) == ITERATIONS
    assert not (tmp_path / "api" / "figures").exists()


@pytest.mark.gl
@pytest.mark.slow
def test_a_custom_goal_selector_drives_the_loop_is_recorded_and_resumes_bit_for_bit(tmp_path, tiny_cache):
    config = api.make_config(TINY, overrides={"run.iterations": ITERATIONS, "run.checkpoint_every": 5})
    whole = api.run_experiment(config, tmp_path / "whole", goal_selector=ConstantGoal, as_frame=False)
    assert np.all(whole.metrics["goal"] == 4)
    assert whole.info["goal_selector"] == f"{__name__}.ConstantGoal"
    assert (tmp_path / "whole" / "figures" / "mse.png").is_file()

    def stop_at_seven(iteration, row):
        if iteration == 7:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        api.run_experiment(config, tmp_path / "cut", goal_selector=ConstantGoal, progress=stop_at_seven)
    with pytest.raises(PemjError, match="was started with goal selector .*ConstantGoal"):
        api.resume_experiment(tmp_path / "cut")
    cli = subprocess.run([sys.executable, "-m", "pemj", "run", "--resume", str(tmp_path / "cut")],
                         capture_output=True, text=True, timeout=300)
    assert cli.returncode == 2 and "resume it from Python" in cli.stderr and "Traceback" not in cli.stderr
    resumed = api.resume_experiment(tmp_path / "cut", goal_selector=ConstantGoal, plots=False)
    assert resumed.info["resumed"] == 1
    assert (tmp_path / "cut" / "metrics.csv").read_bytes() == (tmp_path / "whole" / "metrics.csv").read_bytes()
    with pytest.raises(PemjError, match="paper's goal selection"):
        api.resume_experiment(_finished_run(tmp_path / "paper"), goal_selector=ConstantGoal)
    from pemj.experiment.verify import verify_run

    with pytest.raises(PemjError,
                       match=r"verify it from Python with pemj.experiment.verify.verify_run\(folder, goal_selector="):
        verify_run(tmp_path / "whole", iterations=6)
    assert verify_run(tmp_path / "whole", iterations=6, goal_selector=ConstantGoal).identical  # what it points to


@pytest.mark.gl
@pytest.mark.slow
def test_run_grid_then_its_table_and_report(tmp_path, tiny_cache):
    events = []
    data = api.run_grid([TINY], tmp_path, seeds=2, iterations=ITERATIONS, overrides={"monitor.min_dwell": 5},
                        workers=1, on_event=lambda kind, name, payload: events.append((kind, name)))
    assert {run["status"] for run in data["runs"].values()} == {"finished"}
    assert ("finished", "tiny/seed1") in events
    assert json.loads((tmp_path / "grid.json").read_text())["runs"].keys() == data["runs"].keys()
    assert RunLog(tmp_path / "tiny" / "seed0").read_config()["monitor"]["min_dwell"] == 5
    table = api.load_grid_metrics(tmp_path, as_frame=False)
    assert len(table["iteration"]) == 2 * ITERATIONS and set(table["seed"]) == {0, 1}
    report = api.build_report(tmp_path)
    assert report == tmp_path / "report" / "report.md" and "| 1 | tiny | 2 |" in report.read_text()


@pytest.mark.slow
def test_configs_load_by_name_from_an_installed_wheel_outside_the_repository(tmp_path):
    """The wheel carries the configs (pemj.configs): make_config("exp4") works in a folder that is no checkout."""
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                            str(tmp_path / "dist"), str(root)], capture_output=True, text=True, timeout=300)
    assert built.returncode == 0, built.stderr[-2000:]
    wheel = next((tmp_path / "dist").glob("pemj-*.whl"))
    target = tmp_path / "site"
    installed = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
                                str(wheel)], capture_output=True, text=True, timeout=300)
    assert installed.returncode == 0, installed.stderr[-2000:]
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    code = ("import pemj; assert pemj.__file__.startswith(%r), pemj.__file__; c = pemj.make_config('exp4'); "
            "t = pemj.make_config('tiny.yaml'); print(c.goals.fixed, c.run.greedy_probability, t.run.iterations)"
            % str(target))
    done = subprocess.run([sys.executable, "-c", code], cwd=elsewhere, capture_output=True, text=True, timeout=120,
                          env={**__import__("os").environ, "PYTHONPATH": str(target)})
    assert done.returncode == 0, done.stderr[-2000:]
    expected = api.make_config(str(root / "configs" / "exp4.yaml"))
    assert done.stdout.split() == [str(expected.goals.fixed), str(expected.run.greedy_probability), "40"]


def test_run_grid_outside_a_main_guard_is_refused_in_one_line_and_inside_one_it_is_not(tmp_path):
    import subprocess
    import sys

    unguarded = tmp_path / "unguarded.py"
    unguarded.write_text("import pemj\n\npemj.run_grid(['tiny'], 'grid', seeds=1, iterations=2)\n")
    done = subprocess.run([sys.executable, str(unguarded)], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode != 0
    assert "put the code that calls it (line 3) under if __name__ == \"__main__\":" in done.stderr
    assert not (tmp_path / "grid").exists(), "refused before anything ran"
    wrapped = tmp_path / "wrapped.py"
    wrapped.write_text("import pemj\n\n\ndef main():\n    pemj.run_grid(['tiny'], 'grid', seeds=1, iterations=2)\n\n\n"
                       "main()\n")
    done = subprocess.run([sys.executable, str(wrapped)], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert "(line 8) under if __name__" in done.stderr, "a call through a function is found at its top-level line"
    from pemj.api import _check_main_guard

    _check_main_guard()  # pytest's own __main__ calls it from no top level of a script: nothing to refuse


@pytest.mark.gl
def test_a_grid_streams_every_row_to_a_listener_and_shows_a_bar_when_asked(tmp_path, tiny_cache, capsys):
    rows = []

    def listen(kind, name, payload):
        if kind == "row":
            rows.append((name, payload))

    api.run_grid([TINY], tmp_path / "grid", seeds="0-1", iterations=3, workers=2, on_event=listen,
                 stream_rows=True, show_progress=True)
    assert sorted((name, row["iteration"]) for name, row in rows) == [
        (f"tiny/seed{seed}", t) for seed in (0, 1) for t in range(3)]
    written = api.load_metrics(tmp_path / "grid" / "tiny" / "seed1", as_frame=False)
    streamed = [row for name, row in rows if name == "tiny/seed1"]
    assert [row["forward_mse"] for row in sorted(streamed, key=lambda r: r["iteration"])] == list(
        written["forward_mse"])
    assert "pemj grid" in capsys.readouterr().err, "the bar asked for"


def test_the_api_shows_a_bar_only_where_the_caller_is_interactive(monkeypatch):
    assert api._wants_progress(True) and not api._wants_progress(False)
    assert not api._wants_progress(None), "pytest is no interactive session"
    monkeypatch.setitem(sys.modules, "ipykernel", object())
    assert api._wants_progress(None), "a notebook gets the widget"
