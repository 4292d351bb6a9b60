"""The rough edges of issue "Rough edges, third round", each through the CLI where a user types it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pemj.cli import main

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "tiny.yaml")


def _cli(argv, capsys) -> tuple[int, str, str]:
    try:
        status = main(argv)
    except SystemExit as exit_:
        status = exit_.code
    captured = capsys.readouterr()
    return status, captured.out, captured.err


@pytest.fixture
def tiny_run(tiny_cache, tmp_path, capsys):
    """A finished 12-iteration run of the tiny world, with checkpoints every 4 iterations."""
    folder = tmp_path / "run"
    status, _, err = _cli(["run", "--config", TINY, "--iterations", "12", "--set", "run.checkpoint_every=4",
                           "--no-plots", "--out", str(folder)], capsys)
    assert status == 0, err
    return folder


@pytest.mark.gl
def test_a_checkpoint_without_its_fields_is_refused_before_the_plan(tiny_run, capsys):
    from pemj.experiment.runlog import CHECKPOINT_FORMAT, _TREE_KEY

    info = json.loads((tiny_run / "run.json").read_text())
    info["status"] = "interrupted"
    (tiny_run / "run.json").write_text(json.dumps(info))
    np.savez(tiny_run / "checkpoint.npz", **{_TREE_KEY: np.array(json.dumps({"format": CHECKPOINT_FORMAT,
                                                                             "iteration": 4}))})
    status, out, err = _cli(["run", "--resume", str(tiny_run)], capsys)
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "checkpoint.npz lacks learner, goal_som" in lines[0], err
    assert "delete it to restart the run from iteration 0" in lines[0] and "plan" not in err


@pytest.mark.gl
def test_a_cae_of_another_code_size_is_refused_before_the_plan(tiny_cache, tmp_path, capsys):
    from pemj.learning.cae import build_cae, save_cae

    weights = save_cae(build_cae("light", code_size=16), tmp_path / "small.pt")
    status, out, err = _cli(["run", "--config", TINY, "--set", f"cae.weights={weights}", "--set",
                             "cae.architecture=light", "--out", str(tmp_path / "out")], capsys)
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "has code_size 16, this run needs 32" in lines[0], err
    assert not (tmp_path / "out").exists()


def test_report_names_a_damaged_run_as_damaged_on_the_console_too(tmp_path, capsys):
    from test_report import _fake_run

    rng = np.random.default_rng(0)
    for name in ("exp0", "exp4"):
        for seed in range(2):
            _fake_run(tmp_path / name / f"seed{seed}", seed, 2.0, 1.0, rng)
    (tmp_path / "exp4" / "seed1" / "metrics.csv").write_text("iteration,forward_mse\nnot,a number\n")
    status, out, err = _cli(["report", str(tmp_path)], capsys)
    assert status == 0, err
    assert "1 left out: exp4/seed1 (damaged)" in err
    assert "exp4/seed1 (damaged)" in (tmp_path / "report" / "report.md").read_text()


@pytest.mark.gl
def test_a_coarse_jpeg_folder_names_the_grid_step_that_fits_it(tiny_cache, tmp_path, capsys):
    from pemj.common.config import build_config
    from pemj.world.dataset import write_jpeg_folder
    from pemj.world.sources import dataset_of

    folder = write_jpeg_folder(dataset_of(build_config([TINY])), tmp_path / "jpegs")
    status, out, err = _cli(["run", "--set", "sim.world=lookup", "--set", f"dataset.authors_folder={folder}",
                             "--iterations", "5", "--out", str(tmp_path / "out")], capsys)
    assert status == 2, err
    lines = err.strip().splitlines()
    assert "no frame at (0, 5) mm" in lines[-1] and "set dataset.grid_step_mm=50" in lines[-1], err


def test_every_python_snippet_in_the_docs_imports_pemj_first():
    import re

    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for block in re.findall(r"```python\n(.*?)```", path.read_text(), re.S):
            imports = [line for line in block.splitlines() if line.startswith(("import ", "from "))]
            assert not imports or imports[0].startswith(("import pemj", "from pemj")), (path.name, imports[0])


def test_pemj_numerics_gives_a_program_that_imports_numpy_first_the_portable_kernels(tmp_path):
    import os
    import subprocess
    import sys

    from pemj.common.numerics import _unsupported_reason

    exports = subprocess.run([sys.executable, "-m", "pemj", "numerics"], capture_output=True, text=True, timeout=120)
    assert exports.returncode == 0, exports.stderr
    if _unsupported_reason() is not None:
        assert exports.stdout.startswith("# ")
        return
    environment = {**os.environ}
    for line in exports.stdout.splitlines():
        name, value = line.removeprefix("export ").split("=", 1)
        environment[name] = value.strip("'")
    program = ("import numpy, scipy.linalg\nimport pemj\nfrom pemj.common import numerics\n"
               "print(numerics.record()['pinned'])")
    done = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, timeout=300,
                          env=environment, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "could not be pinned" not in done.stderr and done.stdout.strip() == "True"
    unpinned = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, timeout=300,
                              env={k: v for k, v in os.environ.items() if k not in environment or k == "PATH"
                                   or k == "HOME"}, cwd=tmp_path)
    assert "could not be pinned" in unpinned.stderr and "pemj numerics" in unpinned.stderr


def test_run_json_records_which_cpu_ran_it():
    from pemj.common.numerics import cpu_info

    info = cpu_info()
    for field in ("vendor", "model", "family", "model_number", "stepping", "microcode"):
        assert field in info
    if Path("/proc/cpuinfo").is_file():
        assert info["family"] != "unknown" and info["stepping"] != "unknown", info


GRID_SCRIPT = """
import sys
import pemj

if __name__ == "__main__":
    pemj.run_grid([sys.argv[1]], sys.argv[2], seeds=2, iterations=int(sys.argv[3]), workers=1)
    print("grid returned")
"""


@pytest.mark.gl
@pytest.mark.slow
def test_run_grid_from_python_into_a_log_file_prints_lines_and_ends_on_sigterm_in_one(tiny_cache, tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "grid_script.py"
    script.write_text(GRID_SCRIPT)
    log = tmp_path / "grid.log"
    with open(log, "w") as handle:
        done = subprocess.run([sys.executable, str(script), TINY, str(tmp_path / "g1"), "8"], stdout=handle,
                              stderr=subprocess.STDOUT, timeout=600, cwd=tmp_path)
    text = log.read_text()
    assert done.returncode == 0, text
    assert "pemj: grid: preparing the runs' inputs" in text and "pemj: grid: 16/16 iterations (100%)" in text, text
    assert "\r" not in text and "grid returned" in text
    with open(log, "w") as handle:
        process = subprocess.Popen([sys.executable, str(script), TINY, str(tmp_path / "g2"), "2000"], stdout=handle,
                                   stderr=subprocess.STDOUT, cwd=tmp_path)
        deadline = time.time() + 300
        while time.time() < deadline and not list((tmp_path / "g2").glob("*/seed0/checkpoint.npz")):
            time.sleep(0.5)
        process.send_signal(signal.SIGTERM)
        status = process.wait(timeout=300)
    text = log.read_text()
    assert status == -signal.SIGTERM, text
    assert "Traceback" not in text, text
    assert "terminated (SIGTERM); its unfinished runs are marked interrupted; the same call continues it" in text
    assert os.path.isfile(tmp_path / "g2" / "tiny" / "seed0" / "checkpoint.npz")


@pytest.mark.gl
def test_pemj_dataset_into_a_log_file_writes_plain_lines(tmp_path):
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "pemj", "dataset", "--config", TINY, "--out",
                           str(tmp_path / "tiny.npz")], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "\r" not in done.stderr, "no carriage-return bar in a log"
    assert "pemj: scanning (" in done.stderr and "256/256 (100%)" in done.stderr, done.stderr


def test_a_run_preparation_says_what_it_does_once_a_stage_reached_100_percent():
    from pemj.cli.progress import _RunPreparation
    from pemj.common.config import build_config

    preparation = _RunPreparation(build_config([TINY]), [])
    progress = preparation("dataset")
    progress(10, 256)
    assert preparation.doing == "loading the dataset (or scanning it)"
    progress(256, 256)
    assert preparation.doing == "writing the scanned dataset into the cache"


@pytest.mark.gl
def test_gym_make_says_when_it_scans_for_the_look_up_world(pemj_cache, caplog):
    import logging

    gym = pytest.importorskip("gymnasium")
    import pemj

    with pytest.warns(UserWarning, match=r"not cached yet: scanning its 256 frames now .*dataset\.path"):
        with caplog.at_level(logging.INFO, logger="pemj"):
            env = gym.make(pemj.GYMNASIUM_ENV_ID, config_files=[TINY], world="lookup")
    env.close()
    assert any("256/256 frames (100%)" in record.getMessage() for record in caplog.records)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # cached now: nothing to say
        gym.make(pemj.GYMNASIUM_ENV_ID, config_files=[TINY], world="lookup").close()


@pytest.mark.gl
def test_a_resume_keeps_the_runs_no_plots_and_drawing_is_said(tiny_cache, tmp_path, capsys):
    folder = tmp_path / "run"
    status, out, err = _cli(["run", "--config", TINY, "--iterations", "8", "--set", "run.checkpoint_every=4",
                             "--no-plots", "--out", str(folder)], capsys)
    assert status == 0, err
    assert json.loads((folder / "run.json").read_text())["figures"] is False
    info = json.loads((folder / "run.json").read_text())
    info.update(status="interrupted")
    (folder / "run.json").write_text(json.dumps(info))
    (folder / "checkpoint.npz").unlink()  # the resume starts again from iteration 0
    status, out, err = _cli(["run", "--resume", str(folder)], capsys)
    assert status == 0, err
    assert not (folder / "figures").exists()
    assert "no figures drawn (the run was started with --no-plots)" in out
    other = tmp_path / "drawn"
    status, out, err = _cli(["run", "--config", TINY, "--iterations", "4", "--out", str(other)], capsys)
    assert status == 0, err
    assert f"pemj: drawing the figures into {other / 'figures'}" in err


SLOW_PROBE = """
import os, sys, warnings
import pemj.world.gl as gl

gl._PROBE = "import time\\ntime.sleep(30)\\n"
gl.PROBE_TIMEOUTS_S = (0.3, 0.6)
try:
    print("backend:", gl.ensure_backend())
except Exception as error:
    print("error:", error)
"""


def test_a_gl_probe_that_does_not_answer_is_not_taken_for_a_missing_library(tmp_path):
    import os
    import subprocess
    import sys

    environment = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    done = subprocess.run([sys.executable, "-c", SLOW_PROBE], capture_output=True, text=True, timeout=120,
                          env=environment, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    line = done.stdout.strip()
    assert line.startswith("error: no offscreen GL backend answered in time (egl: no answer in 0 + 1 s over 2 tries")
    assert "not a missing library" in line and "apt-get install" not in line
    named = subprocess.run([sys.executable, "-c", SLOW_PROBE], capture_output=True, text=True, timeout=120,
                           env={**environment, "MUJOCO_GL": "egl"}, cwd=tmp_path)
    assert named.stdout.strip() == "backend: egl", named.stdout + named.stderr
    assert "the egl probe gave no answer" in named.stderr and "busy, not missing a library" in named.stderr


@pytest.mark.gl
@pytest.mark.slow
def test_grid_workers_stop_within_an_iteration_of_their_driver_being_killed(tiny_cache, tmp_path):
    """Iterations of seconds (every sample of a random motor move, one every 0.25 mm, rendered and offered to the
    memory): before, a worker noticed its driver's death at its next progress message, up to 10 iterations later;
    now within :data:`pemj.experiment.grid.runs.DRIVER_WATCH_S`, and it stops at the end of the iteration under way (the
    bound
    allows that iteration, the next one if the kill came as one ended, and the process's exit)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from pemj.experiment.grid.runs import DRIVER_GONE
    from pemj.experiment.runlog import RunLog

    out = tmp_path / "grid"
    driver = subprocess.Popen([sys.executable, "-m", "pemj", "grid", "--configs", TINY, "--seeds", "1",
                               "--iterations", "400", "--workers", "1", "--set", "selection.command_rule=random_motor",
                               "--set", "memory.offer_probability=1", "--set", "memory.capacity=1000",
                               "--set", "sim.sample_spacing_mm=0.25",
                               "--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)
    run = out / "tiny" / "seed0"
    deadline = time.time() + 300
    while time.time() < deadline and not (run / "checkpoint.npz").exists():
        time.sleep(0.2)
    worker = json.loads((run / ".lock").read_text())["pid"]
    driver.send_signal(signal.SIGKILL)
    driver.wait()
    killed = time.monotonic()
    while time.monotonic() - killed < 60:
        try:
            os.kill(worker, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    stopped_after = time.monotonic() - killed
    record = json.loads((run / "run.json").read_text())
    seconds_per_iteration = sum(record["timings_s"].values()) / max(record["iterations_done"], 1)
    assert stopped_after < 2 * seconds_per_iteration + 3.0, (stopped_after, seconds_per_iteration)
    info = RunLog(run).read_info()
    assert info["status"] == "interrupted" and DRIVER_GONE in info["error"], info
    print(f"worker stopped {stopped_after:.2f} s after its driver was killed; {seconds_per_iteration:.2f} s an "
          "iteration")


def test_the_time_left_follows_a_pace_that_slows_down():
    from pemj.cli.progress import remaining_seconds

    durations = [0.05] * 400 + [0.5] * 60  # the load rose: iterations ten times slower lately
    memory = [1000.0] * 460  # a full memory: the cost model has nothing to fit
    assert remaining_seconds(durations, memory, 1000, 1000) >= 1000 * 0.5, "never less than the latest pace"


def test_the_plan_says_when_the_machine_is_loaded(monkeypatch, tmp_path):
    import os

    from pemj.cli import plan as cli
    from pemj.common.config import build_config

    monkeypatch.setattr(os, "getloadavg", lambda: (16.0, 12.0, 8.0))
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    from pemj.experiment.preparation import resolve

    plan = cli._plan(resolve(build_config([TINY])), tmp_path / "run", 0, True)
    line = next(line for line in plan if line.startswith("pemj:   load"))
    assert "load average is 16.0 on 2 cores" in line and "expect about 8× longer" in line
    monkeypatch.setattr(os, "getloadavg", lambda: (0.5, 0.5, 0.5))
    quiet = cli._plan(resolve(build_config([TINY])), tmp_path / "r", 0, True)
    assert not any(line.startswith("pemj:   load") for line in quiet)


def test_a_grids_frame_keeps_the_types_and_the_index_of_a_runs(tmp_path):
    pandas = pytest.importorskip("pandas")
    from test_report import _fake_run

    from pemj import api

    rng = np.random.default_rng(0)
    for name in ("exp4", "random_motor"):
        for seed in range(2):
            _fake_run(tmp_path / name / f"seed{seed}", seed, 2.0, 1.0, rng)
    frame = api.load_grid_metrics(tmp_path, as_frame=True)
    assert list(frame.index.names) == ["experiment", "seed", "iteration"]
    run = api.load_metrics(tmp_path / "exp4" / "seed0", as_frame=True)
    assert frame.loc[("exp4", 0)]["forward_mse"].equals(run["forward_mse"])
    assert frame["goal"].dtype == run["goal"].dtype == np.int64
    assert frame["samples"].dtype == run["samples"].dtype, "a column the runs left empty stays as a run's"
    columns = api.load_grid_metrics(tmp_path, as_frame=False)
    assert columns["goal"].dtype == np.int64 and columns["seed"].dtype == np.int64
    assert isinstance(frame, pandas.DataFrame)


def test_goal_slope_ticks_are_plain_numbers_around_the_threshold():
    from pemj.presentation.plots import symlog_ticks

    assert symlog_ticks(2.0, 11.0) == [-10.0, -2.0, 0.0, 2.0, 10.0]
    assert symlog_ticks(0.001, 0.05) == [-0.01, -0.001, 0.0, 0.001, 0.01]


def test_a_run_made_on_another_node_records_the_grids_command_and_the_drivers_cae_path(tmp_path, monkeypatch):
    from pemj.experiment.grid import RunSpec
    from pemj.experiment.grid.records import record_driver
    from pemj.experiment.runlog import RunLog

    node_cache = tmp_path / "node-cache"
    monkeypatch.setenv("PEMJ_CACHE", str(node_cache))
    folder = tmp_path / "exp4" / "seed0"
    folder.mkdir(parents=True)
    RunLog(folder).write_info({"command": "/ray/default_worker.py --node-ip-address=10.0.0.2",
                               "cae": {"cae_file": str(node_cache / "cae" / "cae-paper.pt"), "cae_source": "cached"}})
    spec = RunSpec("exp4", ("configs/exp4.yaml",), ("run.seed=0",), 0, "exp4/seed0",
                   command="pemj grid --configs configs/exp4.yaml --seeds 1 --backend ray",
                   driver_cache="/home/me/.cache/pemj")
    record_driver(spec, folder)
    info = RunLog(folder).read_info()
    assert info["command"] == spec.command and info["worker_command"].startswith("/ray/default_worker.py")
    assert info["cae"]["cae_file"] == "/home/me/.cache/pemj/cae/cae-paper.pt"
    assert info["cae"]["cae_file_on_node"] == str(node_cache / "cae" / "cae-paper.pt")
    assert record_driver(spec, folder) is None, "a second call changes nothing"


def test_a_local_grid_plans_its_command_and_cache(tmp_path):
    from pemj.common.cache import cache_path
    from pemj.experiment.grid import plan_grid

    spec = plan_grid([TINY], 1)[0]
    assert spec.driver_cache == str(cache_path()) and spec.command
