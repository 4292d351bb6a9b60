"""The experiment loop end to end: determinism, resume after a kill, the CLI, bad input."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pemj.common.config import build_config
from pemj.experiment.runlog import METRIC_COLUMNS, RunLog

pytestmark = [pytest.mark.gl, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "tiny.yaml")


def _pemj(*args, cwd, check=False, timeout=300):
    """Run the CLI in a subprocess with the shared test cache; returns the CompletedProcess."""
    result = subprocess.run([sys.executable, "-m", "pemj", *args], cwd=cwd, capture_output=True, text=True,
                            timeout=timeout, env=os.environ.copy())
    if check:
        assert result.returncode == 0, result.stderr[-3000:]
    return result


def _run(folder, sets=()):
    from pemj.experiment.loop import start_run

    return start_run(build_config([TINY], list(sets)), folder)


def test_same_seed_gives_byte_identical_metrics(tmp_path, tiny_cache):
    _run(tmp_path / "a")
    _run(tmp_path / "b")
    a = (tmp_path / "a" / "metrics.csv").read_bytes()
    assert a == (tmp_path / "b" / "metrics.csv").read_bytes()
    metrics = RunLog(tmp_path / "a").read_metrics()
    assert metrics["iteration"].size == 40
    assert np.all(np.isfinite(metrics["forward_mse"]))


def test_other_seed_gives_other_metrics(tmp_path, tiny_cache):
    _run(tmp_path / "a", ["run.iterations=12"])
    _run(tmp_path / "b", ["run.iterations=12", "run.seed=1"])
    assert (tmp_path / "a" / "metrics.csv").read_bytes() != (tmp_path / "b" / "metrics.csv").read_bytes()


def test_metrics_rows_are_complete_and_consistent(tmp_path, tiny_cache):
    _run(tmp_path / "run", ["run.greedy_probability=0.3"])
    metrics = RunLog(tmp_path / "run").read_metrics()
    assert set(metrics) == set(METRIC_COLUMNS)
    random_rows = metrics["random_command"] == 1
    assert random_rows.any() and (~random_rows).any()
    assert np.all(np.isnan(metrics["goal_error"][random_rows]))
    assert np.all(np.isfinite(metrics["goal_error"][~random_rows]))
    assert np.all((metrics["goal"] >= 0) & (metrics["goal"] <= 8))
    assert np.all((metrics["command_x"] >= 0) & (metrics["command_x"] <= 1))
    assert np.all(metrics["samples"] >= 1)
    assert np.all(np.abs(metrics["valence_system"]) < 1)
    assert np.all((metrics["buffer_size"] >= 10) & (metrics["buffer_size"] <= 50))
    assert list(np.flatnonzero(metrics["mse_updated"])) == [0], "40 iterations: one MSE update, at 0"


def test_resume_after_kill_matches_an_uninterrupted_run(tmp_path, tiny_cache):
    sets = ["--set", "run.iterations=200", "--set", "run.checkpoint_every=15"]
    _pemj("run", "--config", TINY, *sets, "--out", str(tmp_path / "whole"), "--no-plots", cwd=tmp_path, check=True)
    process = subprocess.Popen([sys.executable, "-m", "pemj", "run", "--config", TINY, *sets,
                                "--out", str(tmp_path / "killed"), "--no-plots"], cwd=tmp_path,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=os.environ.copy())
    run_json = tmp_path / "killed" / "run.json"
    deadline = time.time() + 240
    while time.time() < deadline:
        if run_json.is_file():
            try:
                if json.loads(run_json.read_text()).get("iterations_done", 0) >= 45:
                    break
            except json.JSONDecodeError:
                pass
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    done = json.loads(run_json.read_text())["iterations_done"]
    assert 45 <= done < 200, "the kill must land in the middle of the run"
    _pemj("run", "--resume", str(tmp_path / "killed"), "--no-plots", cwd=tmp_path, check=True)
    assert (tmp_path / "killed" / "metrics.csv").read_bytes() == (tmp_path / "whole" / "metrics.csv").read_bytes()
    assert json.loads(run_json.read_text())["resumed"] == 1


def test_cli_run_writes_a_self_describing_folder_and_figures(tmp_path, tiny_cache):
    out = tmp_path / "run"
    result = _pemj("run", "--config", TINY, "--seed", "3", "--iterations", "20", "--out", str(out), cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "finished" and info["seed"] == 3 and info["iterations_done"] == 20
    assert info["gl_backend"] in ("egl", "osmesa") and info["world"] == "gantry"
    assert set(info["timings_s"]) >= {"physics", "rendering", "encoding", "training", "monitoring"}
    assert "mujoco" in info["versions"] and "--seed 3" in info["command"]
    for name in ("mse.png", "dynamics.png", "goals.png", "valence.png", "exploration.png", "goal_spread.png",
                 "thresholds.png", "camera.gif"):
        assert (out / "figures" / name).stat().st_size > 1000, name
    resumed = _pemj("run", "--resume", str(out), cwd=tmp_path)
    assert resumed.returncode == 0, "resuming a finished run is a no-op"


@pytest.mark.parametrize("args, message", [
    (["--set", "monitor.min_dwel=3"], "unknown key 'monitor.min_dwel'"),
    (["--set", "run.iterations=many"], "run.iterations"),
    (["--set", "memory.offer_probability=2"], "probability"),
    (["--config", "configs/nope.yaml"], "nope.yaml does not exist"),
])
def test_cli_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, args, message, tiny_cache):
    out = tmp_path / "run"
    result = _pemj("run", "--config", TINY, *args, "--out", str(out), cwd=ROOT)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in result.stderr
    assert not out.exists()


def test_cli_refuses_to_overwrite_a_run(tmp_path, tiny_cache):
    out = tmp_path / "run"
    _pemj("run", "--config", TINY, "--iterations", "3", "--out", str(out), "--no-plots", cwd=tmp_path, check=True)
    result = _pemj("run", "--config", TINY, "--iterations", "3", "--out", str(out), cwd=tmp_path)
    assert result.returncode == 2 and "--resume" in result.stderr


def test_cli_missing_run_folder_for_plot_and_resume(tmp_path):
    for args in (["plot", str(tmp_path / "none")], ["run", "--resume", str(tmp_path / "none")]):
        result = _pemj(*args, cwd=tmp_path)
        assert result.returncode == 2 and "not a pemj run folder" in result.stderr


def test_random_command_at_an_mse_update_skips_it_only_with_the_authors_flag(tmp_path, tiny_cache):
    always_random = ["run.iterations=2", "run.greedy_probability=1.0"]
    _run(tmp_path / "pemj", always_random)
    _run(tmp_path / "authors", always_random + ["monitor.authors_skip_updates_on_random=true"])
    assert RunLog(tmp_path / "pemj").read_metrics()["mse_updated"][0] == 1
    assert RunLog(tmp_path / "authors").read_metrics()["mse_updated"][0] == 0


def test_authors_crash_flag_stops_a_run_whose_first_command_is_random(tmp_path, tiny_cache):
    from pemj.common.errors import PemjError

    with pytest.raises(PemjError, match="authors' code exits here"):
        _run(tmp_path / "crash", ["run.iterations=2", "run.greedy_probability=1.0",
                                  "monitor.authors_crash_on_first_random=true"])
    _run(tmp_path / "fine", ["run.iterations=2", "run.greedy_probability=1.0"])


@pytest.mark.gl
def test_every_goal_of_a_larger_som_gets_its_columns(tiny_cache, tmp_path):
    """goals.grid = 4 gives 16 goals, and metrics.csv has a slope and a buffer column for each of them."""
    result = _pemj("run", "--config", TINY, "--set", "goals.grid=4", "--iterations", "5", "--out", str(tmp_path / "g4"),
                   "--no-plots", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    metrics = RunLog(tmp_path / "g4").read_metrics()
    assert {f"slope_goal_{g}" for g in range(16)} <= set(metrics) and "slope_goal_16" not in metrics
    assert np.all(metrics["goal"] < 16)


@pytest.mark.gl
def test_progress_into_a_log_file_is_plain_lines(tiny_cache, tmp_path):
    """With stderr not a terminal, `pemj run` writes whole lines (no carriage returns), the last at the end."""
    result = _pemj("run", "--config", TINY, "--out", str(tmp_path / "logged"), "--no-plots", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "\r" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("pemj: iteration ")]
    assert lines and lines[-1].startswith("pemj: iteration 40/40 (100%) in the gantry world")
    assert "ms/iteration" in lines[-1]
