"""The grid: local processes and Ray, resume, failures, and a report from the folders."""

import contextlib
import json
from pathlib import Path

import pytest

from pemj.common.errors import PemjError
from pemj.experiment.grid import plan_grid, run_grid
from pemj.presentation.report import build_report
from pemj.experiment.runlog import RunLog

pytestmark = [pytest.mark.gl, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "tiny.yaml")
ITERATIONS = 12


def _events():
    seen = []
    return seen, lambda kind, name, payload: seen.append((kind, name))


def test_plan_validates_before_running(tmp_path):
    with pytest.raises(PemjError, match="matched no file"):
        plan_grid([], 2)
    bad = tmp_path / "bad.yaml"
    bad.write_text("run:\n  iteration: 3\n")
    with pytest.raises(PemjError, match="unknown key 'run.iteration'"):
        plan_grid([str(bad)], 2)
    specs = plan_grid([TINY], 3, iterations=5)
    assert [spec.folder for spec in specs] == ["tiny/seed0", "tiny/seed1", "tiny/seed2"]


def test_seeds_are_a_count_or_chosen_seeds_and_run_seed_is_refused(tmp_path):
    from pemj.experiment.grid import parse_seeds

    assert parse_seeds(3) == parse_seeds("3") == [0, 1, 2]
    assert parse_seeds("1000-1002,2000") == [1000, 1001, 1002, 2000]
    assert parse_seeds("7-7") == [7] and parse_seeds([5, 2, 5]) == [5, 2]
    for bad, words in (("0", "count from 1"), ("99999999999", "count from 1"), ("10-8", "runs backwards"),
                       ("1000-", "neither a seed nor a range"), ("a,b", "neither a seed nor a range"),
                       ([], "chose no seed"), ("0-99999", "more than"), ("99999999999-99999999999", "must lie in")):
        with pytest.raises(PemjError, match=words):
            parse_seeds(bad)
    specs = plan_grid([TINY], "1000-1001", iterations=5)
    assert [spec.folder for spec in specs] == ["tiny/seed1000", "tiny/seed1001"]
    assert [spec.config().run.seed for spec in specs] == [1000, 1001]
    with pytest.raises(PemjError, match="not --set run.seed"):
        plan_grid([TINY], 2, sets=["run.seed=1000"])


def test_pemj_grid_runs_exactly_the_chosen_seeds_and_refuses_a_set_run_seed(tmp_path, tiny_cache, capsys):
    from pemj.cli import main

    grid = tmp_path / "grid"
    assert main(["grid", "--configs", TINY, "--seeds", "1000-1001", "--iterations", "3", "--workers", "2",
                 "--out", str(grid)]) == 0
    assert sorted(path.name for path in (grid / "tiny").iterdir()) == ["seed1000", "seed1001"]
    assert [RunLog(grid / "tiny" / name).read_info()["seed"] for name in ("seed1000", "seed1001")] == [1000, 1001]
    capsys.readouterr()
    assert main(["grid", "--configs", TINY, "--seeds", "2", "--set", "run.seed=1000", "--out",
                 str(tmp_path / "other")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--seeds" in err[0] and "not --set run.seed" in err[0]
    assert not (tmp_path / "other").exists()


def test_local_grid_runs_resumes_and_reports(tmp_path, tiny_cache):
    specs = plan_grid([TINY], 2, iterations=ITERATIONS)
    seen, on_event = _events()
    data = run_grid(specs, tmp_path, workers=2, on_event=on_event)
    assert all(run["status"] == "finished" for run in data["runs"].values())
    assert ("finished", "tiny/seed0") in seen and ("finished", "tiny/seed1") in seen
    a = (tmp_path / "tiny/seed0/metrics.csv").read_bytes()
    assert a != (tmp_path / "tiny/seed1/metrics.csv").read_bytes()

    seen, on_event = _events()
    run_grid(specs, tmp_path, workers=2, on_event=on_event)
    assert seen == [("skipped", "tiny/seed0"), ("skipped", "tiny/seed1")]
    assert (tmp_path / "tiny/seed0/metrics.csv").read_bytes() == a

    report = build_report(tmp_path).read_text()
    assert "| 1 | tiny | 2 |" in report


def test_a_killed_run_restarts_from_its_checkpoint(tmp_path, tiny_cache):
    from pemj.experiment.loop import start_run
    from pemj.common.config import build_config

    spec = plan_grid([TINY], 1, iterations=ITERATIONS)[0]
    folder = tmp_path / spec.folder

    def die(iteration, row):
        if iteration == 7:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        start_run(build_config(list(spec.config_files), list(spec.sets)), folder, die)
    assert RunLog(folder).phase() == "partial"
    seen, on_event = _events()
    run_grid([spec], tmp_path, workers=1, on_event=on_event)
    assert RunLog(folder).phase() == "finished"
    info = json.loads((folder / "run.json").read_text())
    assert info["resumed"] == 1 and info["iterations_done"] == ITERATIONS
    fresh = tmp_path / "fresh"
    start_run(build_config(list(spec.config_files), list(spec.sets)), fresh)
    assert (folder / "metrics.csv").read_bytes() == (fresh / "metrics.csv").read_bytes()


def test_a_failing_run_is_reported_and_the_others_complete(tmp_path, tiny_cache):
    failing = tmp_path / "crash.yaml"
    text = Path(TINY).read_text().replace("run:\n", "run:\n  greedy_probability: 1.0\n", 1)
    failing.write_text(text + "monitor:\n  authors_crash_on_first_random: true\n")
    specs = plan_grid([TINY, str(failing)], 1, iterations=ITERATIONS)
    seen, on_event = _events()
    data = run_grid(specs, tmp_path, workers=2, on_event=on_event)
    assert data["runs"]["tiny/seed0"]["status"] == "finished"
    crash = data["runs"]["crash/seed0"]
    assert crash["status"] == "failed" and "authors' code exits here" in crash["error"]
    assert ("failed", "crash/seed0") in seen
    assert json.loads((tmp_path / "grid.json").read_text())["runs"]["crash/seed0"]["status"] == "failed"


@pytest.mark.ray
def test_ray_grid_matches_the_local_grid(tmp_path, tiny_cache):
    ray = pytest.importorskip("ray")
    sets = ["run.checkpoint_every=4"]
    specs = plan_grid([TINY], 2, iterations=ITERATIONS, sets=sets)
    run_grid(specs, tmp_path / "local", workers=2)
    seen, synced = [], []

    def on_event(kind, name, payload):
        seen.append((kind, name))
        if kind == "checkpoint":
            synced.append((name, payload, RunLog(tmp_path / "ray" / name).phase()))

    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False,
             runtime_env={"env_vars": {"PEMJ_CACHE": str(tmp_path / "ray-cache")}})
    try:
        data = run_grid(specs, tmp_path / "ray", backend="ray", on_event=on_event)
    finally:
        ray.shutdown()
    assert all(run["status"] == "finished" for run in data["runs"].values())
    for spec in specs:
        local = (tmp_path / "local" / spec.folder / "metrics.csv").read_bytes()
        assert (tmp_path / "ray" / spec.folder / "metrics.csv").read_bytes() == local
        assert (tmp_path / "ray" / spec.folder / "checkpoint.npz").is_file()
        assert ("progress", spec.name) in seen
        assert [(i, state) for name, i, state in synced if name == spec.name] == [
            (4, "partial"), (8, "partial"), (12, "partial")], "every checkpoint, the last one (still running) too"


def test_grid_and_report_through_the_cli(tmp_path, tiny_cache):
    import gzip
    import subprocess
    import sys

    out = tmp_path / "grid"
    command = [sys.executable, "-m", "pemj", "grid", "--configs", TINY, "--seeds", "2", "--iterations", "4",
               "--workers", "2", "--out", str(out)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "2 of 2 runs finished" in result.stdout
    assert "\r" not in result.stderr, "into a log file the grid writes plain lines, not a bar"
    assert result.stderr.splitlines()[-1].startswith("pemj: grid: 8/8 iterations (100%), 2 of 2 runs done, 0 failed")
    report = subprocess.run([sys.executable, "-m", "pemj", "report", str(out)], capture_output=True, text=True,
                            timeout=300)
    assert report.returncode == 0, report.stderr[-3000:]
    assert (out / "report" / "report.md").is_file()
    missing = subprocess.run([sys.executable, "-m", "pemj", "report", str(tmp_path / "none")], capture_output=True,
                             text=True, timeout=300)
    assert missing.returncode == 2 and "is not a folder" in missing.stderr
    packed = tmp_path / "packed"
    compressed = subprocess.run([*command[:-1], str(packed), "--compress"], capture_output=True, text=True, timeout=600)
    assert compressed.returncode == 0, compressed.stderr[-3000:]
    for seed in (0, 1):
        run = packed / "tiny" / f"seed{seed}"
        assert not (run / "metrics.csv").exists()
        plain = (out / "tiny" / f"seed{seed}" / "metrics.csv").read_bytes()
        assert gzip.decompress((run / "metrics.csv.gz").read_bytes()) == plain
    again = subprocess.run([*command[:-1], str(packed), "--compress"], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and "2 of 2 runs finished" in again.stdout
    assert again.stderr.splitlines()[-1] == "pemj: grid: 8/8 iterations (100%), 2 of 2 runs done, 0 failed"
    assert subprocess.run([sys.executable, "-m", "pemj", "report", str(packed)], capture_output=True,
                          timeout=300).returncode == 0
    assert (packed / "report" / "report.json").read_text().replace(str(packed), "") == \
        (out / "report" / "report.json").read_text().replace(str(out), "")


def test_a_grid_killed_with_sigkill_resumes_with_nothing_lost(tmp_path, tiny_cache):
    import os
    import signal
    import subprocess
    import sys
    import time

    from pemj.common.config import build_config
    from pemj.experiment.loop import start_run

    iterations = 120
    out = tmp_path / "grid"
    folder = out / "tiny" / "seed0"
    command = [sys.executable, "-m", "pemj", "grid", "--configs", TINY, "--seeds", "1", "--iterations",
               str(iterations), "--workers", "1", "--out", str(out)]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and process.poll() is None:
        info = folder / "run.json"
        if info.is_file() and json.loads(info.read_text()).get("iterations_done", 0) >= 20:
            break
        time.sleep(0.02)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    assert RunLog(folder).phase() == "partial"

    spec = plan_grid([TINY], 1, iterations=iterations)[0]
    data = run_grid([spec], out, workers=1)
    assert data["runs"]["tiny/seed0"]["status"] == "finished", data["runs"]["tiny/seed0"]
    info = json.loads((folder / "run.json").read_text())
    assert info["resumed"] == 1 and info["iterations_done"] == iterations
    fresh = tmp_path / "fresh"
    start_run(build_config(list(spec.config_files), list(spec.sets)), fresh)
    assert (folder / "metrics.csv").read_bytes() == (fresh / "metrics.csv").read_bytes()


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, ended but not yet reaped by its new parent, does not)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "\nState:\tZ" not in status


def test_a_worker_whose_driver_is_killed_stops_its_run_interrupted_instead_of_running_on(tmp_path, tiny_cache):
    """SIGKILL to the driver alone (an OOM kill, `kill -9`): its worker used to run on, orphaned, holding the run
    folder; now its next message finds the pipe broken, and the run stops at the end of that iteration, marked
    interrupted and resumable, and its worker exits."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from pemj.experiment.grid.runs import DRIVER_GONE
    from pemj.experiment.runlog import RunLock

    iterations = 5000
    out = tmp_path / "grid"
    info = out / "tiny" / "seed0" / "run.json"
    command = [sys.executable, "-m", "pemj", "grid", "--configs", TINY, "--seeds", "1", "--iterations",
               str(iterations), "--workers", "1", "--out", str(out)]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and process.poll() is None:
            if info.is_file() and json.loads(info.read_text()).get("iterations_done", 0) >= 20:
                break
            time.sleep(0.02)
        assert info.is_file(), "the run never started"
        worker = RunLock(info.parent).holder()["pid"]
        os.kill(process.pid, signal.SIGKILL)
        process.wait()
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and RunLock(info.parent).holder() is not None:
            time.sleep(0.1)
        run = json.loads(info.read_text())
        assert run["status"] == "interrupted", run
        assert DRIVER_GONE in run["error"] and run["iterations_done"] < iterations
        while time.monotonic() < deadline and _alive(worker):
            time.sleep(0.1)
        assert not _alive(worker), f"worker {worker} runs on"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)


def test_an_interrupted_grid_stops_its_workers_and_records_the_session(tmp_path, tiny_cache, take_sigint_as_ctrl_c):
    """SIGINT to the driver alone (not its process group): no worker goes on writing a run folder,
    and grid.json keeps the interrupted session."""
    import signal
    import subprocess
    import sys
    import time

    from pemj.experiment.runlog import RunLock

    out = tmp_path / "grid"
    folder = out / "tiny" / "seed0"
    command = [sys.executable, "-m", "pemj", "grid", "--configs", TINY, "--seeds", "1", "--iterations", "2000",
               "--workers", "1", "--out", str(out)]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                               preexec_fn=take_sigint_as_ctrl_c)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        info = folder / "run.json"
        if info.is_file() and json.loads(info.read_text()).get("iterations_done", 0) >= 20:
            break
        time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    assert process.wait(timeout=120) != 0
    holder = RunLock(folder).holder()
    assert holder is None or holder["alive"] is False, holder
    size = (folder / "metrics.csv").stat().st_size
    time.sleep(2)
    assert (folder / "metrics.csv").stat().st_size == size, "a worker kept writing after the driver stopped"
    history = json.loads((out / "grid.json").read_text())["session_history"]
    assert history and history[-1]["interrupted"] is True


def test_a_sigtermed_grid_stops_its_workers_marks_its_runs_and_resumes_to_the_same_bytes(tmp_path, tiny_cache):
    """kill, timeout, Slurm and systemd send SIGTERM: the driver stops every worker (each ends its iteration
    and marks its run interrupted), records the session, exits with 143 and leaves no process behind; the
    same command then finishes the runs with the bytes of an uninterrupted grid."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out, reference = tmp_path / "grid", tmp_path / "reference"
    # 200 iterations, so that neither run can finish while the other is still starting (with 60, one worker that
    # started a few seconds late under load saw the other run finish before the SIGTERM came)
    base = [sys.executable, "-m", "pemj", "grid", "--configs", TINY, "--seeds", "2", "--iterations", "200",
            "--workers", "2"]
    process = subprocess.Popen([*base, "--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               start_new_session=True, text=True)
    folders = [out / "tiny" / f"seed{seed}" for seed in (0, 1)]
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        infos = [folder / "run.json" for folder in folders]
        if all(info.is_file() and json.loads(info.read_text()).get("iterations_done", 0) >= 10 for info in infos):
            break
        time.sleep(0.05)
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=90) == 143, process.stderr.read()[-2000:]
    err = process.stderr.read()
    assert "Traceback" not in err, "the workers end quietly"
    assert err.strip().splitlines()[-1] == (f"pemj: grid {out} terminated (SIGTERM); its unfinished runs are marked "
                                            "interrupted; the same command continues it from their last checkpoints")
    time.sleep(3)
    with pytest.raises(ProcessLookupError):
        os.killpg(process.pid, 0)  # no worker of the grid's process group is left
    grid = json.loads((out / "grid.json").read_text())
    assert grid["session_history"][-1]["interrupted"] is True
    for folder in folders:
        info = RunLog(folder).read_info()
        assert info["status"] == "interrupted" and "SIGTERM" in info["error"], info
        assert grid["runs"][f"tiny/{folder.name}"]["status"] == "interrupted"
        assert RunLog(folder).phase() == "partial"
    done = subprocess.run([*base, "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    from pemj.common.config import build_config
    from pemj.experiment.loop import start_run

    for seed, folder in enumerate(folders):  # the uninterrupted runs, in this process (a grid's run is this run)
        start_run(build_config([TINY], ["run.iterations=200", f"run.seed={seed}"]), reference / folder.name)
        assert (folder / "metrics.csv").read_bytes() == (reference / folder.name / "metrics.csv").read_bytes()


def test_two_grids_on_one_folder_give_one_grid_and_one_refusal_that_touches_nothing(tmp_path, tiny_cache):
    import subprocess
    import sys
    import time

    out = tmp_path / "grid"
    command = [sys.executable, "-m", "pemj", "grid", "--configs", TINY, "--seeds", "1", "--iterations", "40",
               "--workers", "1", "--out", str(out)]
    first = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (out / "grid.json").is_file() and time.monotonic() < deadline:
        time.sleep(0.05)
    second = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert second.returncode == 2, second.stderr[-2000:]
    assert second.stderr.strip().count("\n") == 0 and "being written by another pemj grid" in second.stderr
    out_first, err_first = first.communicate(timeout=300)
    assert first.returncode == 0, err_first[-2000:]
    grid = json.loads((out / "grid.json").read_text())
    assert grid["sessions"] == 1 and len(grid["session_history"]) == 1, "the refused grid wrote nothing"
    info = RunLog(out / "tiny" / "seed0").read_info()
    assert info["status"] == "finished" and info["iterations_done"] == 40


def test_a_grid_worker_never_marks_a_run_folder_another_process_holds(tmp_path, tiny_cache):
    from pemj.experiment.grid.runs import execute_run
    from pemj.experiment.runlog import RunLock

    import yaml

    spec = plan_grid([TINY], 1, iterations=5)[0]
    folder = tmp_path / spec.folder
    folder.mkdir(parents=True)
    (folder / "config.yaml").write_text(yaml.safe_dump(spec.resolved, sort_keys=False))
    (folder / "run.json").write_text(json.dumps({"status": "running", "iterations_done": 0}))
    with RunLock(folder):
        result = execute_run(spec, folder)
    assert result["status"] == "busy" and "being written by another pemj process" in result["error"]
    assert json.loads((folder / "run.json").read_text()) == {"status": "running", "iterations_done": 0}


def test_a_grid_continued_with_other_settings_is_refused_before_anything_runs(tmp_path, tiny_cache, capsys):
    from pemj.cli import main

    out = tmp_path / "grid"
    base = ["grid", "--configs", TINY, "--iterations", "3", "--workers", "1", "--out", str(out)]
    assert main([*base, "--seeds", "1"]) == 0
    capsys.readouterr()
    assert main([*base, "--seeds", "2", "--set", "models.batch_size=8"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "would not match" in err[0] and "models.batch_size=16 there, 8 now" in err[0]
    assert "add --set models.batch_size=16 to continue the grid as it began" in err[0]
    assert not (out / "tiny" / "seed1").exists()
    assert main([*base, "--seeds", "2"]) == 0
    assert RunLog(out / "tiny" / "seed1").phase() == "finished"
    capsys.readouterr()
    rows = (out / "tiny" / "seed0" / "metrics.csv").read_bytes()
    longer = ["grid", "--configs", TINY, "--iterations", "5", "--workers", "1", "--out", str(out), "--seeds", "2"]
    assert main(longer) == 2  # the finished runs of 3 iterations are not "the grid's 5 iterations, finished"
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ran with other settings than this grid's" in err[0], err
    assert "run.iterations=3 there, 5 now" in err[0]
    assert (out / "tiny" / "seed0" / "metrics.csv").read_bytes() == rows
