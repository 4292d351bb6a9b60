"""Bad input of every kind gives one line on stderr, exit status 2, no traceback, and leaves nothing behind.

Each case is typed through the CLI (in this process, through :func:`pemj.cli.main`, except where the
GL backend must be chosen afresh, which needs a new process). The working folder is compared before
and after: a refused command must not leave a file or a folder there.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pemj.cli import main

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "tiny.yaml")
RUN = ["run", "--config", TINY, "--out", "out"]

CONFIG_VALUES = [
    ("run.seed=-1", "run.seed must not be negative"),
    ("run.checkpoint_every=0", "run.checkpoint_every must be positive"),
    ("models.learning_rate=.nan", "models.learning_rate must be a finite number"),
    ("models.learning_rate=.inf", "models.learning_rate must be a finite number"),
    ("run.iterations=0", "run.iterations must be positive"),
    ("models.rho=1.5", "models.rho must lie strictly between 0 and 1"),
    ("models.inverse_dropout=1.0", "models.inverse_dropout must lie in [0, 1)"),
    ("memory.offer_probability=2", "is a probability"),
    ("models.forward_hidden=[0]", "models.forward_hidden must be positive"),
    ("models.forward_hidden=foo", "must be a list of integers"),
    ("goals.grid=0", "goals.grid must be positive"),
    ("cae.architecture=huge", "cae.architecture must be one of"),
    ("cae.device=gpu", "cae.device must be one of auto, cpu, cuda"),
    ("run.tensorboard=yes please", "run.tensorboard in --set run.tensorboard=yes please must be true or false"),
    ("monitor.threshold_units=weird", "monitor.threshold_units must be one of"),
    ("sim.world=moon", "sim.world must be one of gantry, lookup"),
    ("sim.motor_range_mm=-5", "sim.motor_range_mm must be positive"),
    ("monitor.sigma_min=0.2", "sigma_min must not exceed"),
    ("monitor.t_at_sigma_min=1", "t_at_sigma_min must be below"),
    ("unknown.key=1", "unknown key 'unknown'"),
    ("run.bogus=1", "unknown key 'run.bogus'"),
    ("run.iterations=abc", "must be an integer"),
    ("goals.fixed=maybe", "must be true or false"),
    ("run.seed=1.5", "must be an integer"),
    ("noequals", "--set expects section.key=value"),
    ("sim.motor_range_mm=800", "may not exceed dataset.grid_max_mm"),
]


def _run_cli(argv, capsys) -> tuple[int, str]:
    try:
        status = main(argv)
    except SystemExit as exit_:  # argparse's usage errors
        status = exit_.code
    return status, capsys.readouterr().err


def _tree(folder: Path) -> set[str]:
    return {str(path.relative_to(folder)) for path in folder.rglob("*")}


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """An empty working folder, with the cache outside it."""
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("PEMJ_CACHE", str(tmp_path / "cache"))
    return work


def _assert_refused(status, err, message, work, before):
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("pemj: error: ") and message in lines[0], lines[0]
    assert "Traceback" not in err
    assert _tree(work) == before, f"left behind: {_tree(work) - before}"


@pytest.mark.parametrize("assignment, message", CONFIG_VALUES)
def test_a_bad_config_value_is_refused(workdir, capsys, assignment, message):
    before = _tree(workdir)
    status, err = _run_cli([*RUN, "--set", assignment], capsys)
    _assert_refused(status, err, message, workdir, before)


def _files(work: Path) -> None:
    (work / "a_file").write_text("not a folder\n")
    (work / "binary.yaml").write_bytes(bytes(range(256)) * 4)
    (work / "twice.yaml").write_text("run:\n  seed: 1\nrun:\n  iterations: 5\n")
    (work / "broken.yaml").write_text("run: [1, 2\n")
    (work / "list.yaml").write_text("- 1\n- 2\n")
    (work / "a_folder").mkdir()
    jpegs = work / "jpegs"
    jpegs.mkdir()
    (jpegs / "x000_y000.jpeg").write_bytes(b"")
    (jpegs / "photo.jpeg").write_bytes(b"")
    for name, text in (("empty_config", ""), ("bad_config", "run: [1, 2\n")):
        folder = work / name
        folder.mkdir()
        (folder / "run.json").write_text('{"status": "running", "iterations_done": 0}\n')
        (folder / "config.yaml").write_text(text)
    (work / "bomb.yaml").write_text("a: &a [x, x, x, x, x, x, x, x, x]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]\n"
                                    "c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b]\nrun: {iterations: 3}\n")
    (work / "huge.yaml").write_text("# " + "x" * 1_100_000 + "\nrun: {iterations: 3}\n")
    (work / "binary.pt").write_bytes(bytes(range(256)) * 4)
    (work / "bad.npz").write_bytes(b"PK\x03\x04" + bytes(100))
    _run_folders(work)


def _run_folders(work: Path) -> None:
    """Run folders damaged in each way a resume, verify or plot must refuse before any work."""
    import yaml

    from pemj.common.config import build_config, config_to_dict
    from pemj.experiment.runlog import metric_columns

    resolved = yaml.safe_dump(config_to_dict(build_config([TINY])), sort_keys=False)
    header = ",".join(metric_columns()) + "\n"
    for name, files in (
            ("damaged_checkpoint", {"metrics.csv": header, "checkpoint.npz": "not a zip"}),
            ("damaged_metrics", {"metrics.csv": header + "abc\n" + ",".join("1" for _ in metric_columns()) + "\n"
                                 + ",".join("x" for _ in metric_columns()) + "\n"}),
            ("no_metrics", {}),
            ("no_rows", {"metrics.csv": header})):
        folder = work / name
        folder.mkdir()
        (folder / "config.yaml").write_text(resolved)
        (folder / "run.json").write_text('{"status": "interrupted", "iterations_done": 10}\n')
        for file, text in files.items():
            (folder / file).write_text(text)
    (work / "preparing").mkdir()
    (work / "preparing" / ".lock").write_text("")


ARGUMENTS_AND_FILES = [
    (["run", "--seed", "-1", "--config", TINY, "--out", "out"], "run.seed must not be negative"),
    (["run", "--iterations", "0", "--config", TINY, "--out", "out"], "run.iterations must be positive"),
    (["run", "--seed", "abc"], "invalid int value"),
    (["bogus"], "invalid choice"),
    (["grid"], "the following arguments are required: --configs"),
    (["grid", "--configs", TINY, "--workers", "0", "--out", "g"], "--workers must be at least 1"),
    (["grid", "--configs", TINY, "--seeds", "0", "--out", "g"], "--seeds must be a count from 1"),
    (["diagnose", "--updates", "0", "--out", "d"], "--updates and --memory must be positive"),
    (["run", "--resume", "empty_config", "--seed", "1"], "drop the other options"),
    (["run", "--resume", "empty_config", "--tensorboard"], "drop the other options"),
    (["run", "--resume", "empty_config", "--device", "cpu"], "drop the other options"),
    (["run", "--device", "gpu"], "invalid choice: 'gpu'"),
    (["run", "--resume", "nowhere"], "is not a pemj run folder"),
    (["run", "--config", "missing.yaml"], "does not exist"),
    (["run", "--config", "binary.yaml"], "is not a text file"),
    (["run", "--config", "twice.yaml"], "key 'run' appears twice"),
    (["run", "--config", "broken.yaml"], "is not valid YAML"),
    (["run", "--config", "list.yaml"], "must hold a mapping"),
    (["run", "--config", TINY, "--out", "a_file"], "is a file, not a folder"),
    (["run", "--config", TINY, "--out", "a_file/run"], "a folder above it is a file"),
    (["dataset", "--config", TINY, "--out", "a_file/data.npz"], "which is a file"),
    (["dataset", "--config", TINY, "--out", "a_folder"], "is a folder, not a file"),
    (["grid", "--configs", TINY, "--out", "a_file"], "is a file, not a folder"),
    (["diagnose", "--config", TINY, "--out", "a_file"], "is a file, not a folder"),
    (["train-cae", "--config", TINY, "--weights", "a_folder"], "is a folder, not a file"),
    (["train-cae", "--config", TINY, "--out", "a_file"], "is a file, not a folder"),
    (["run", "--resume", "empty_config"], "is damaged (empty or not a mapping)"),
    (["run", "--resume", "bad_config"], "is damaged (not YAML)"),
    (["plot", "a_folder"], "is not a pemj run folder"),
    (["report", "a_folder"], "holds no finished run"),
    (["diagnose", "--config", TINY, "--dataset", "missing.npz", "--out", "d"], "does not exist"),
    (["diagnose", "--config", TINY, "--jpeg-folder", "jpegs", "--out", "d"], "is not named x{XXX}_y{YYY}.jpeg"),
    (["run", "--config", "bomb.yaml"], "aliases (*name) are not allowed"),
    (["config", "--config", "bomb.yaml"], "aliases (*name) are not allowed"),
    (["run", "--config", "huge.yaml"], "a pemj config is a few kB"),
    (["run", "--config", "/dev/zero"], "is not a regular file"),
    (["run", "--config", "a_folder"], "is not a regular file"),
    (["run", "--config", TINY, "--iterations", "20000000", "--out", "out"], "an iteration that is 14 days"),
    (["run", "--config", TINY, "--set", "run.iterations=1e20", "--out", "out"], "must be an integer"),
    (["config", "--set", "run.iterations=100000000000"], "that is 190.3 years"),
    (["run", "--config", TINY, "--set", "sim.scene=no-such-scene.xml", "--out", "out"], "scene file"),
    (["run", "--config", TINY, "--set", "dataset.test_size=100000", "--out", "out"], "must be smaller than the scan's"),
    (["run", "--config", TINY, "--set", "cae.weights=missing.pt", "--out", "out"], "missing.pt does not exist"),
    (["run", "--config", TINY, "--set", "cae.weights=binary.pt", "--out", "out"], "is corrupt or truncated"),
    (["run", "--config", TINY, "--set", "dataset.path=bad.npz", "--out", "out"], "bad.npz is truncated or unreadable"),
    (["run", "--config", TINY, "--set", "dataset.path=missing.npz", "--out", "out"], "missing.npz does not exist"),
    (["run", "--resume", "damaged_checkpoint"], "checkpoint.npz is damaged or not a pemj checkpoint"),
    (["run", "--resume", "damaged_metrics"], "holds a value that is not a number"),
    (["run", "--resume", "preparing"], "stopped while it prepared"),
    (["grid", "--configs", TINY, "--seeds", "10-8", "--out", "g"], "runs backwards"),
    (["grid", "--configs", TINY, "--seeds", "a,b", "--out", "g"], "is neither a seed nor a range"),
    (["grid", "--configs", TINY, "--seeds", "99999999999", "--out", "g"], "a count from 1 to 10,000"),
    (["grid", "--configs", TINY, "--seeds", "0-99999", "--out", "g"], "holds more than 10,000 seeds"),
    (["grid", "--configs", TINY, "--set", "run.seed=1000", "--out", "g"], "not --set run.seed"),
    (["grid", "--configs", TINY, "--set", "sim.scene=no-such-scene.xml", "--out", "g"], "scene file"),
    (["bench", "loop", "--config", TINY, "--repeats", "0"], "--repeats must be at least 1, not 0"),
    (["bench", "learning", "--repeats", "-2"], "--repeats must be at least 1, not -2"),
    (["bench", "loop", "--config", TINY, "--iterations", "0"], "must be at least 1, not 0"),
    (["bench", "costs", "--iterations", "50"], "--iterations is for 'bench loop', not 'bench costs'"),
    (["verify", "nowhere"], "is not a pemj run folder"),
    (["verify", "no_metrics"], "holds no metrics.csv or metrics.csv.gz"),
    (["verify", "no_rows"], "has no complete metrics row yet"),
    (["plot", "no_rows"], "has no metrics row yet"),
    (["verify", "no_rows", "--iterations", "0"], "--iterations must be at least 1"),
    (["verify", "preparing"], "stopped while it prepared"),
]


@pytest.mark.parametrize("argv, message", ARGUMENTS_AND_FILES)
def test_a_bad_argument_or_file_is_refused(workdir, capsys, argv, message):
    _files(workdir)
    before = _tree(workdir)
    status, err = _run_cli(argv, capsys)
    _assert_refused(status, err, message, workdir, before)


NEEDS_A_GPU = [
    ["run", "--config", TINY, "--device", "cuda", "--out", "out"],
    ["run", "--config", TINY, "--set", "cae.device=cuda", "--out", "out"],
    ["train-cae", "--config", TINY, "--device", "cuda", "--out", "o", "--weights", "w.pt"],
    ["grid", "--configs", TINY, "--set", "cae.device=cuda", "--out", "g"],
    ["bench", "learning", "--device", "cuda"],
]


@pytest.mark.parametrize("argv", NEEDS_A_GPU)
def test_cuda_where_torch_sees_no_gpu_is_refused_before_any_work(workdir, capsys, monkeypatch, argv):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    before = _tree(workdir)
    status, err = _run_cli(argv, capsys)
    _assert_refused(status, err, "cae.device is cuda, but", workdir, before)


@pytest.mark.parametrize("argv", [
    ["run", "--config", TINY, "--tensorboard", "--out", "out"],
    ["run", "--config", TINY, "--set", "run.tensorboard=true", "--out", "out"],
    ["grid", "--configs", TINY, "--seeds", "1", "--tensorboard", "--out", "g"],
])
def test_tensorboard_without_its_package_is_refused_with_the_install_line(workdir, capsys, monkeypatch, argv):
    for name in ("tensorboard", "torch.utils.tensorboard"):
        monkeypatch.setitem(sys.modules, name, None)  # as if the extra were not installed
    before = _tree(workdir)
    status, err = _run_cli(argv, capsys)
    _assert_refused(status, err, "install it with pip install 'pemj[tensorboard]'", workdir, before)


@pytest.mark.parametrize("cache, message", [("a_file", "is a file, not a folder"),
                                            ("a_file/cache", "a folder above it is a file")])
def test_a_bad_cache_folder_is_refused(workdir, capsys, monkeypatch, cache, message):
    _files(workdir)
    monkeypatch.setenv("PEMJ_CACHE", str(workdir / cache))
    before = _tree(workdir)
    status, err = _run_cli(["diagnose", "--config", TINY, "--out", "d"], capsys)
    _assert_refused(status, err, message, workdir, before)


@pytest.mark.parametrize("backend, message", [("foo", "MUJOCO_GL=foo is not supported"),
                                              ("glfw", "glfw needs a display")])
def test_a_bad_gl_backend_is_refused_before_anything_is_written(tmp_path, backend, message):
    env = {**os.environ, "MUJOCO_GL": backend, "PEMJ_CACHE": str(tmp_path / "cache")}
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    result = subprocess.run([sys.executable, "-m", "pemj", "run", "--config", TINY, "--out", "out"], cwd=tmp_path,
                            env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and message in result.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.gl
def test_two_runs_on_one_folder_give_one_run_and_one_refusal(tiny_cache, tmp_path):
    """Started together on one --out, exactly one run exits 0; the other is refused in one line and the
    folder holds one run, whole (its config and metrics are those of the run that won)."""
    import json

    command = [sys.executable, "-m", "pemj", "run", "--config", TINY, "--out", str(tmp_path / "shared"), "--no-plots"]
    first = subprocess.Popen([*command, "--seed", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    second = subprocess.Popen([*command, "--seed", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    results = [(process.wait(timeout=300), process.stderr.read()) for process in (first, second)]
    statuses = sorted(status for status, _ in results)
    assert statuses == [0, 2], results
    refusal = next(err for status, err in results if status == 2).strip().splitlines()
    assert len(refusal) == 1 and ("being written by another pemj process" in refusal[0]
                                  or "already holds a run" in refusal[0]), refusal
    winner = 0 if results[0][0] == 0 else 1
    folder = tmp_path / "shared"
    info = json.loads((folder / "run.json").read_text())
    assert info["status"] == "finished" and info["seed"] == winner
    assert f"seed: {winner}" in (folder / "config.yaml").read_text()
    assert not (folder / ".lock").exists()


@pytest.mark.gl
def test_a_killed_run_reads_as_dead_and_an_interrupted_one_says_so(tiny_cache, tmp_path, take_sigint_as_ctrl_c):
    import json
    import signal
    import time

    from pemj.experiment.runlog import RunLog

    folder = tmp_path / "killed"
    command = [sys.executable, "-m", "pemj", "run", "--config", TINY, "--out", str(folder), "--no-plots",
               "--iterations", "4000"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not (folder / "checkpoint.npz").exists():
        time.sleep(0.2)
    assert "running (pid" in RunLog(folder).state()
    live = subprocess.run([sys.executable, "-m", "pemj", "plot", str(folder)], capture_output=True, text=True,
                          timeout=300)
    assert live.returncode == 0 and "running (pid" in live.stderr, "pemj plot draws a run that is still going"
    assert (folder / "figures" / "mse.png").stat().st_size > 5_000 and process.poll() is None
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=60)
    assert json.loads((folder / "run.json").read_text())["status"] == "running"
    assert RunLog(folder).state().startswith("dead:")
    plot = subprocess.run([sys.executable, "-m", "pemj", "plot", str(folder)], capture_output=True, text=True,
                          timeout=300)
    assert plot.returncode == 0 and "dead: its process ended without finishing" in plot.stderr

    resumed = subprocess.Popen([sys.executable, "-m", "pemj", "run", "--resume", str(folder), "--no-plots"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                               preexec_fn=take_sigint_as_ctrl_c)
    deadline = time.time() + 120
    while time.time() < deadline and json.loads((folder / "run.json").read_text()).get("resumed", 0) < 1:
        time.sleep(0.2)
    time.sleep(1.0)  # a few iterations past the checkpoint it resumed from
    resumed.send_signal(signal.SIGINT)
    assert resumed.wait(timeout=60) == 130
    info = json.loads((folder / "run.json").read_text())
    assert info["status"] == "interrupted" and "pemj run --resume" in info["error"]
    assert RunLog(folder).state().startswith("interrupted")
    last = resumed.stderr.read().strip().splitlines()[-1]
    kept = RunLog(folder).checkpoint_iteration()
    assert last.startswith("pemj: interrupted at iteration ") and f"its last checkpoint, iteration {kept}" in last
    reached = len(RunLog(folder).read_metrics()["iteration"])
    assert f"interrupted at iteration {reached};" in last
    assert ("dropped and recomputed, to the same bits, when it resumes" in last) == (reached > kept)
    assert last.endswith(f"continue it with 'pemj run --resume {folder}'")


def test_a_checkpoint_round_trips_every_type_bit_for_bit(tmp_path):
    import numpy as np
    import torch

    from pemj.experiment.runlog import RunLog

    rng = np.random.default_rng(5)
    state = {"iteration": 7, "x": np.float64(0.1) + 1e-17, "i": np.int64(3), "big": 2**100 + 1, "none": None,
             "flag": True, "nan": float("nan"), "array": rng.random((3, 4)),
             "tensor": torch.arange(5, dtype=torch.float32) / 3,
             "tuple": (1, np.zeros(2), [np.ones(1, np.float32)]), "rng": rng.bit_generator.state,
             "int_keys": {0: "a", 3: "b"}, "nested": [{"deep": (None, "s")}]}
    log = RunLog(tmp_path)
    log.save_checkpoint(state)
    back = log.load_checkpoint()
    assert back["format"] == 2 and back["iteration"] == 7 and back["big"] == 2**100 + 1 and back["none"] is None
    assert type(back["x"]) is np.float64 and back["x"] == state["x"] and type(back["i"]) is np.int64
    assert np.isnan(back["nan"]) and back["flag"] is True
    assert back["array"].tobytes() == state["array"].tobytes()
    assert isinstance(back["tensor"], torch.Tensor) and torch.equal(back["tensor"], state["tensor"])
    assert isinstance(back["tuple"], tuple) and back["tuple"][2][0].dtype == np.float32
    assert back["rng"] == state["rng"] and back["int_keys"] == {0: "a", 3: "b"}
    assert back["nested"] == [{"deep": (None, "s")}]


def test_a_crafted_checkpoint_cannot_run_code(tmp_path):
    """A pickle that would run code when loaded, under the old name or dressed as the new format, is refused
    with one line and nothing runs."""
    import pickle

    import numpy as np

    from pemj.common.errors import PemjError
    from pemj.experiment.runlog import RunLog

    marker = tmp_path / "ran"

    class Exploit:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    legacy = tmp_path / "legacy"
    legacy.mkdir()
    (legacy / "checkpoint.pkl").write_bytes(pickle.dumps({"format": 1, "x": Exploit()}))
    with pytest.raises(PemjError, match="pickle from an older pemj"):
        RunLog(legacy).load_checkpoint()
    disguised = tmp_path / "disguised"
    disguised.mkdir()
    np.save(disguised / "payload.npy", np.array([Exploit()], dtype=object), allow_pickle=True)
    (disguised / "checkpoint.npz").write_bytes((disguised / "payload.npy").read_bytes())
    with pytest.raises(PemjError, match="damaged or not a pemj checkpoint"):
        RunLog(disguised).load_checkpoint()
    import zipfile

    with zipfile.ZipFile(disguised / "checkpoint.npz", "w") as archive:
        archive.write(disguised / "payload.npy", "__tree__.npy")
    with pytest.raises(PemjError, match="damaged or not a pemj checkpoint"):
        RunLog(disguised).load_checkpoint()
    assert not marker.exists()


def test_a_resume_on_another_update_path_is_recorded(tmp_path):
    """A checkpoint written on one update path (or CPU) and resumed on another is noted in run.json: the run
    goes on, no longer bit-exact."""
    from pemj.experiment.loop import _note_update_path_change
    from pemj.experiment.runlog import RunLog

    class Learner:
        update_path = {"kind": "compiled-epoch", "numba": "0.6", "cpu": "cpu A"}

    class Experiment:
        learner = Learner()
        iteration = 250

    log = RunLog(tmp_path)
    (tmp_path / "run.json").write_text("{}")
    _note_update_path_change(log, {"kind": "compiled-epoch", "numba": "0.6", "cpu": "cpu A"}, Experiment())
    assert "update_path_changes" not in log.read_info()
    _note_update_path_change(log, {"kind": "autograd", "torch": "2.13.0", "cpu": "cpu B"}, Experiment())
    change = log.read_info()["update_path_changes"][0]
    assert change["at_iteration"] == 250 and change["from"]["kind"] == "autograd" and change["to"]["cpu"] == "cpu A"


def test_version_through_the_cli():
    from pemj import __version__

    result = subprocess.run([sys.executable, "-m", "pemj", "--version"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and result.stdout.strip() == f"pemj {__version__}"


def test_the_camera_gif_has_a_frame_delay(tmp_path):
    import numpy as np
    from PIL import Image

    from pemj.presentation.plots import GIF_FRAME_SECONDS, write_gif

    frames = (np.arange(3 * 64 * 64) % 251).astype(np.uint8).reshape(3, 64, 64)
    path = write_gif({"frames": frames, "iterations": np.arange(3)}, tmp_path / "camera.gif")
    with Image.open(path) as gif:
        gif.seek(1)
        assert gif.info["duration"] == GIF_FRAME_SECONDS * 1000


def test_an_interrupt_that_passed_through_an_exec_still_exits_130(tmp_path):
    """CPython ends a ``python -m`` process by SIGINT, whatever it returns, once a KeyboardInterrupt has
    passed through an ``exec`` of a string (a lazy import that builds a dataclass does one), even if the
    program handled it (``raise SystemExit(main())`` exits by SIGINT here); ``pemj`` exits with 130 all
    the same and says it was interrupted."""
    (tmp_path / "interrupted_pemj.py").write_text(
        "import pemj.cli.registry as registry\n"
        "from pemj.cli import run_console\n"
        "def interrupted(args):\n"
        "    exec('raise KeyboardInterrupt')\n"
        "registry._HANDLERS['config'] = interrupted\n"
        "if __name__ == '__main__':\n"
        "    run_console()\n")
    done = subprocess.run([sys.executable, "-m", "interrupted_pemj", "config"], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path)
    assert done.returncode == 130, done.stderr
    assert done.stderr.strip().endswith("pemj: interrupted") and "Traceback" not in done.stderr
    plain = subprocess.run([sys.executable, "-m", "pemj", "config", "--help"], capture_output=True, text=True,
                           timeout=120)
    assert plain.returncode == 0 and "usage: pemj config" in plain.stdout


def test_a_corrupt_cached_scan_is_refused_before_the_plan(workdir, capsys):
    from pemj.common.config import build_config
    from pemj.world.sources import resolve_world

    cached = resolve_world(build_config([TINY])).dataset_path
    cached.write_bytes(b"PK\x03\x04" + bytes(64))
    before = _tree(workdir)
    status, err = _run_cli(RUN, capsys)
    _assert_refused(status, err, "is truncated or unreadable", workdir, before)


def test_an_empty_pemj_cache_counts_as_unset_and_a_read_only_complete_cache_is_used(tmp_path, monkeypatch):
    from pemj.common.cache import DEFAULT_CACHE, cache_dir

    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("PEMJ_CACHE", "")
    assert cache_dir() == DEFAULT_CACHE.expanduser() and cache_dir().is_dir()
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o555)
    monkeypatch.setenv("PEMJ_CACHE", str(shared))
    try:
        assert cache_dir() == shared, "a read-only cache that exists is used; only a write into it would fail"
    finally:
        shared.chmod(0o755)


def test_a_corrupt_cached_cae_is_refused_before_the_plan(workdir, capsys):
    from pemj.common.cache import cache_dir
    from pemj.common.config import build_config
    from pemj.world.sources import resolve_world

    config = build_config([TINY])
    scene_hash = resolve_world(config).scene_hash
    c = config.cae
    folder = cache_dir() / "cae"
    folder.mkdir(parents=True)
    (folder / f"cae-{c.architecture}-e{c.epochs}-s{c.seed}-{scene_hash}-0123456789abcdef.pt"
     ).write_bytes(b"not a torch file")
    before = _tree(workdir)
    status, err = _run_cli(RUN, capsys)
    _assert_refused(status, err, "is corrupt or truncated", workdir, before)


@pytest.mark.gl
def test_a_run_whose_scene_files_changed_is_not_resumed_in_another_world(tiny_cache, tmp_path, capsys):
    """An MJCF edited between a run's start and its resume (a gain changed in the body the scene includes) used to
    be taken silently: the resume rescanned, trained a new CAE and finished the run in another world. It is now
    refused in one line, and resumes once the files are as they were."""
    import shutil

    from pemj.common.config import build_config
    from pemj.experiment.loop import start_run

    mjcf = tmp_path / "mjcf"
    shutil.copytree(ROOT / "mjcf", mjcf, ignore=shutil.ignore_patterns("__pycache__", "*.py"))
    folder = tmp_path / "run"

    def stop_at_ten(iteration, row):
        if iteration == 10:
            raise KeyboardInterrupt

    config = build_config([TINY], [f"sim.scene={mjcf / 'scene_v3.xml'}", "run.iterations=20"])
    with pytest.raises(KeyboardInterrupt):
        start_run(config, folder, stop_at_ten)
    body = mjcf / "gantry.xml"
    original = body.read_text()
    assert 'kp="' in original
    body.write_text(original.replace('kp="', 'kp="1', 1))
    rows = (folder / "metrics.csv").read_bytes()
    capsys.readouterr()
    assert main(["run", "--resume", str(folder), "--no-plots"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "changed since" in err[0] and "another world" in err[0], err
    assert (folder / "metrics.csv").read_bytes() == rows
    body.write_text(original)
    assert main(["run", "--resume", str(folder), "--no-plots"]) == 0


@pytest.mark.parametrize("command", ["verify", "resume"])
def test_an_archived_run_on_the_removed_update_path_is_refused_with_the_tag(workdir, capsys, command):
    """results/grid-v2 ran on the torch-ops path (before models.compiled_epoch existed); this version has no such
    path, so verifying or resuming one names the tag that has it, before any scan or file."""
    import shutil

    archived = ROOT / "results" / "grid-v2" / "exp4" / "seed0"
    folder = workdir / "archived"
    shutil.copytree(archived, folder)
    if command == "resume":  # cut to 10 rows: unfinished, so that resuming would run
        import gzip
        import json

        rows = gzip.decompress((folder / "metrics.csv.gz").read_bytes()).decode().splitlines(keepends=True)
        (folder / "metrics.csv.gz").unlink()
        (folder / "metrics.csv").write_text("".join(rows[:11]))
        info = json.loads((folder / "run.json").read_text())
        (folder / "run.json").write_text(json.dumps({**info, "status": "stopped", "iterations_done": 10}))
    before = _tree(workdir)
    argv = ["verify", str(folder)] if command == "verify" else ["run", "--resume", str(folder)]
    status, err = _run_cli(argv, capsys)
    _assert_refused(status, err, "git checkout last-torch-ops-path", workdir, before)
