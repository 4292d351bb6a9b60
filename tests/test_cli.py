"""The command line as a user meets it: every --help, the plan and the closing lines of `pemj run` (a new
run, a resumed one, a finished one), the shipped CAE taken or refused, and the README's set-up commands as
.ci/fresh-clone reads them."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pemj.cli import main
from pemj.common.config import build_config
from pemj.experiment.runlog import RunLog

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "tiny.yaml")
MARKUP = ("``", ":class:", ":func:", ":data:", ":mod:", ":meth:", "`")
"""reStructuredText (and Markdown) markup that must not reach a --help."""


def _pemj(*args, cwd):
    return subprocess.run([sys.executable, "-m", "pemj", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300, env=os.environ.copy())


def _help(argv, capsys) -> str:
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--help"])
    assert exit_.value.code == 0
    return capsys.readouterr().out


def test_every_help_is_plain_text_and_explains_every_argument(capsys):
    from pemj.cli.arguments import _parser
    from pemj.cli.registry import _HANDLERS

    for command in ([], *([name] for name in sorted(_HANDLERS))):
        text = _help(command, capsys)
        assert not [mark for mark in MARKUP if mark in text], f"markup in pemj {' '.join(command)} --help:\n{text}"
        assert text.startswith("usage: pemj")
    subcommands = next(action for action in _parser()._actions if action.dest == "command").choices
    for name, parser in subcommands.items():
        assert parser.description, f"pemj {name} --help has no description"
        for action in parser._actions:
            assert action.help, f"pemj {name}: {action.dest} has no help text"
    run = " ".join(_help(["run"], capsys).split())
    assert "run seed (run.seed; default: the config's, 0)" in run
    assert "iterations (run.iterations; default: the config's, 5000)" in run
    assert "run folder (default: runs/<config name>-seed<seed>)" in run
    assert "RUN_DIR a run folder made by pemj run or pemj grid" in " ".join(_help(["plot"], capsys).split())
    assert "GRID_DIR a grid folder made by pemj grid" in " ".join(_help(["report"], capsys).split())


@pytest.mark.gl
def test_a_run_prints_its_plan_and_ends_with_what_it_did(tiny_cache, tmp_path):
    """The plan comes first (cache folder, dataset, CAE, iterations, figures), then the line that says the
    preparation is over, then progress; the closing lines give the wall time and its parts, the last row's
    MSEs beside run.json's predict-the-mean references, and the figures' folder. A resume of the finished
    run runs nothing, says so, and changes nothing."""
    folder = tmp_path / "run"
    from pemj.cli.plan import _known_inputs
    from pemj.experiment.preparation import resolve

    known_references = _known_inputs(resolve(build_config([TINY], ["run.iterations=12"])))[1]
    result = _pemj("run", "--config", TINY, "--iterations", "12", "--out", str(folder), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    err, out = result.stderr, result.stdout
    assert f"pemj: plan (cache folder {tiny_cache}):" in err
    assert "pemj:   dataset     cached: " in err and "pemj:   iterations  0 -> 12 into" in err
    assert "pemj:   CAE         cached: " in err and "its fingerprint matches" in err, "everything cached says so"
    assert "if none matches" not in err
    references = err.split("pemj:   references  ")[1].splitlines()[0]
    if known_references is not None:
        assert f"on a uniform memory: cached: {known_references}" in references
    else:
        assert "from the cache if this dataset and CAE were seen before, else computed now" in references
    assert f"pemj:   figures     {folder / 'figures'}" in err
    assert err.index("pemj: plan") < err.index("pemj: ready after") < err.index("pemj: iteration 12/12")
    assert "dataset loaded, CAE cached (" in err
    info = json.loads((folder / "run.json").read_text())
    metrics = RunLog(folder).read_metrics()
    reference = info["reference"]
    assert f"pemj: {folder} finished: 12 iterations in " in out and "(preparation " in out and ", figures " in out
    assert (f"forward {metrics['forward_mse'][-1]:.4f} ({metrics['forward_mse'][-1] / reference['forward_mean']:.2f}"
            f" x predicting the mean code, {reference['forward_mean']:.4f})") in out
    assert (f"inverse {metrics['inverse_mse'][-1]:.4f} ({metrics['inverse_mse'][-1] / reference['inverse_mean']:.2f}"
            f" x predicting the mean position, {reference['inverse_mean']:.4f})") in out
    assert f"pemj: figures in {folder / 'figures'}; redraw them with 'pemj plot {folder}'" in out
    assert "pemj: note: this is a smoke-test world (a 50 mm scan grid, a 2-epoch CAE)" in out
    from pemj.cli.plan import _smoke_test_note

    assert _smoke_test_note(build_config([])) is None, "the default world is a real one"
    assert (folder / "figures" / "mse.png").stat().st_size > 5_000
    assert info["figures_s"] > 0 and set(info["stage_times_s"]) == {"dataset", "cae", "references",
                                                                          "test_goals"}

    def everything():
        return {path.relative_to(folder): (path.read_bytes(), path.stat().st_mtime_ns)
                for path in sorted(folder.rglob("*")) if path.is_file()}

    before = everything()
    again = _pemj("run", "--resume", str(folder), cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert "pemj: plan" not in again.stderr and "ready after" not in again.stderr
    assert again.stdout.startswith(f"pemj: {folder} had already finished its 12 iterations; nothing was run (")
    assert "preparation" not in again.stdout and "to run it longer, start a new run" in again.stdout
    assert f"forward {metrics['forward_mse'][-1]:.4f} (" in again.stdout
    assert everything() == before, "a finished run is left byte for byte as it is, its figures included"


@pytest.mark.gl
def test_a_resumed_run_counts_only_the_iterations_it_ran(tiny_cache, tmp_path):
    from pemj.experiment.loop import start_run

    folder = tmp_path / "cut"

    def interrupt(iteration, row):
        if iteration == 15:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        start_run(build_config([TINY]), folder, interrupt)
    assert json.loads((folder / "run.json").read_text())["iterations_done"] == 10
    result = _pemj("run", "--resume", str(folder), "--no-plots", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "pemj:   iterations  10 -> 40 into" in result.stderr
    assert "pemj:   CAE         the run's own, " in result.stderr and "(cached when it started)" in result.stderr
    first = result.stdout.splitlines()[0]
    assert first.startswith(f"pemj: {folder} finished: iterations 10 -> 40 in ") and "all sessions took" in first
    assert f"pemj: no figures drawn (--no-plots); draw them with 'pemj plot {folder}'" in result.stdout


@pytest.mark.gl
def test_a_run_takes_the_shipped_cae_that_matches_and_says_why_it_trains_when_none_does(tiny_cache, tmp_path,
                                                                                          monkeypatch, capsys):
    """With the dataset cached and no CAE in the cache: a shipped CAE named for this dataset's fingerprint is
    used (run.json says shipped; nothing is trained or cached); one named for other data is refused, and
    the run says so, before the training starts, and trains one."""
    import pemj.learning.cae as cae
    from pemj.world.sources import resolve_world

    config = build_config([TINY])
    dataset = resolve_world(config).dataset_path
    made = next((tiny_cache / "cae").glob(f"cae-light-e{config.cae.epochs}-s0-*.pt"))
    cache = tmp_path / "cache"
    cache.mkdir()
    shutil.copy(dataset, cache / dataset.name)
    monkeypatch.setenv("PEMJ_CACHE", str(cache))
    shipped = tmp_path / "shipped"
    shipped.mkdir()
    monkeypatch.setattr(cae, "SHIPPED_DIR", shipped)
    shutil.copy(made, shipped / made.name)
    fingerprint = made.stem.rsplit("-", 1)[1]

    argv = ["run", "--config", TINY, "--iterations", "3", "--no-plots", "--out"]
    assert main([*argv, str(tmp_path / "matching")]) == 0
    err = capsys.readouterr().err
    assert "pemj:   CAE         shipped with pemj: " in err and f"-{fingerprint}.pt (made from this dataset" in err
    assert "CAE shipped (" in err and "training" not in err
    record = json.loads((tmp_path / "matching" / "run.json").read_text())["cae"]
    assert record["cae_source"] == "shipped" and record["cae_file"] == str(shipped / made.name)
    assert record["dataset_fingerprint"] == fingerprint
    assert not list((cache / "cae").glob("*.pt")) if (cache / "cae").exists() else True

    other = made.name.replace(fingerprint, "0" * 16)
    (shipped / made.name).rename(shipped / other)
    assert main([*argv, str(tmp_path / "other")]) == 0
    err = capsys.readouterr().err
    note = next(line for line in err.splitlines() if line.startswith("pemj: CAE: "))
    assert f"the shipped CAE for this scene ({other}) was made from a dataset with fingerprint {'0' * 16}" in note
    assert "this dataset's differs" in note and "training one now (2 epochs)" in note
    assert err.index(note) < err.index("pemj: pretraining the CAE"), "said before the training"
    assert json.loads((tmp_path / "other" / "run.json").read_text())["cae"]["cae_source"] == "trained"
    assert (cache / "cae" / made.name).is_file(), "the trained CAE is cached under this dataset's fingerprint"


def test_the_fresh_clone_check_runs_the_readmes_set_up_commands():
    """.ci/fresh-clone finds the README's two set-up commands (apt-get; venv, install and run) and swaps the
    main experiment for the README's smoke test; --as-written keeps the main experiment."""
    from pemj.world.gl import PACKAGES

    smoke = subprocess.run(["bash", ".ci/fresh-clone", "--dry-run"], cwd=ROOT, capture_output=True, text=True,
                           timeout=60)
    assert smoke.returncode == 0, smoke.stderr
    system, install = smoke.stdout.splitlines()
    assert system.startswith("+ apt-get update && apt-get install -y ")
    assert {word for word in PACKAGES.split() if word.startswith("lib")} <= set(system.split())
    assert install.startswith("+ python3 -m venv .venv && . .venv/bin/activate && pip install torch==2.13.0")
    assert install.endswith("&& pemj run --config configs/tiny.yaml")
    written = subprocess.run(["bash", ".ci/fresh-clone", "--dry-run", "--as-written"], cwd=ROOT, capture_output=True,
                             text=True, timeout=60)
    assert written.stdout.splitlines()[1].endswith("&& pemj run --config configs/exp4.yaml")


def test_a_finished_run_resumes_without_write_access_and_refused_writes_are_one_line(tmp_path, monkeypatch, capsys):
    """--resume of a finished run takes no lock and writes nothing; a write the machine refuses (a read-only
    folder, a full disk) ends in one line that names the file, and for a full disk the free space."""
    import errno

    import pemj.presentation.plots
    import pemj.experiment.runlog
    from pemj.cli import main

    folder = tmp_path / "run"
    folder.mkdir()
    config = build_config([TINY], ["run.iterations=3"])
    from pemj.common.config import config_to_dict

    import yaml

    (folder / "config.yaml").write_text(yaml.safe_dump(config_to_dict(config), sort_keys=False))
    (folder / "run.json").write_text(json.dumps({"status": "finished", "iterations_done": 3,
                                                 "reference": {"forward_mean": 1.0, "inverse_mean": 1.0}}))
    (folder / "metrics.csv").write_text(",".join(pemj.experiment.runlog.metric_columns()) + "\n")

    def no_lock(self):
        raise PermissionError(errno.EACCES, "Permission denied", str(self.path))

    monkeypatch.setattr(pemj.experiment.runlog.RunLock, "acquire", no_lock)
    assert main(["run", "--resume", str(folder), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert "had already finished its 3 iterations" in out
    assert f"it has no figures yet; draw them with 'pemj plot {folder}'" in out  # none were drawn: not "are in"

    def refused(run_dir):
        raise PermissionError(errno.EROFS, "Read-only file system", str(Path(run_dir) / "figures" / "mse.png"))

    monkeypatch.setattr(pemj.presentation.plots, "plot_run", refused)
    assert main(["plot", str(folder)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"cannot write {folder / 'figures' / 'mse.png'} (Read-only file system)" in err[0]

    def full(run_dir):
        raise OSError(errno.ENOSPC, "No space left on device", str(Path(run_dir) / "figures" / "mse.png"))

    monkeypatch.setattr(pemj.presentation.plots, "plot_run", full)
    assert main(["plot", str(folder)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"no space left to write {folder / 'figures' / 'mse.png'}" in err[0]
    from pemj.common.files import mount_point

    assert f"the file system at {mount_point(folder)} is full" in err[0] and "MB free" in err[0]

    def full_without_a_name(run_dir):  # a write or fsync on an open file: the OS names no file
        with open(Path(run_dir) / "figures" / "note.txt", "w") as handle:
            raise pemj.common.files.naming(OSError(errno.ENOSPC, "No space left on device"), handle.name)

    import pemj.common.files

    monkeypatch.setattr(pemj.presentation.plots, "plot_run", full_without_a_name)
    (folder / "figures").mkdir(exist_ok=True)
    assert main(["plot", str(folder)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"no space left to write {folder / 'figures' / 'note.txt'}" in err[0]


def test_a_full_disk_during_an_atomic_write_names_the_file(tmp_path, monkeypatch):
    import errno

    import pemj.common.files

    def no_space(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(pemj.common.files.os, "fsync", no_space)
    with pytest.raises(OSError) as raised:
        pemj.common.files.atomic_write_text(tmp_path / "run.json", "{}")
    assert raised.value.filename == str(tmp_path / "run.json") and not list(tmp_path.iterdir())


def test_a_resume_that_finds_the_run_finished_by_another_process_says_it_ran_nothing(tmp_path, monkeypatch, capsys):
    """--resume reads run.json (still running), then waits for the lock while the live run finishes: it must
    not claim the other process's iterations as its own."""
    import yaml

    import pemj.experiment.runlog
    from pemj.cli import main
    from pemj.common.config import config_to_dict

    folder = tmp_path / "run"
    folder.mkdir()
    config = build_config([TINY], ["run.iterations=3"])
    (folder / "config.yaml").write_text(yaml.safe_dump(config_to_dict(config), sort_keys=False))
    (folder / "metrics.csv").write_text(",".join(pemj.experiment.runlog.metric_columns()) + "\n")
    states = iter([{"status": "running", "iterations_done": 2}] * 2)
    finished = {"status": "finished", "iterations_done": 3, "reference": {"forward_mean": 1.0, "inverse_mean": 1.0}}
    (folder / "run.json").write_text(json.dumps(finished))
    monkeypatch.setattr(pemj.experiment.runlog.RunLog, "read_info", lambda self: next(states, finished))
    assert main(["run", "--resume", str(folder), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert "finished its 3 iterations in another process while this one waited; nothing was run here" in out
    assert "iterations 2 -> 3" not in out


@pytest.fixture
def slow_references(monkeypatch):
    """The reference-level stage slowed by 1.5 s, and heartbeat lines every 0.25 s instead of LOG_LINE_SECONDS."""
    import time

    import pemj.cli.progress
    import pemj.experiment.diagnose

    real = pemj.experiment.diagnose.cached_run_references

    def slow(*args, **kwargs):
        time.sleep(1.5)
        return real(*args, **kwargs)

    monkeypatch.setattr(pemj.cli.progress, "LOG_LINE_SECONDS", 0.25)
    monkeypatch.setattr(pemj.experiment.diagnose, "cached_run_references", slow)


@pytest.mark.gl
def test_a_run_into_a_log_file_never_goes_quiet_while_it_prepares(tiny_cache, tmp_path, slow_references, capsys):
    """stderr is no terminal here (captured): while a (slowed) preparation stage runs, a line comes at least every
    LOG_LINE_SECONDS (shortened for the test), naming what the preparation does."""
    assert main(["run", "--config", TINY, "--iterations", "3", "--out", str(tmp_path / "run"), "--no-plots"]) == 0
    err = capsys.readouterr().err.splitlines()
    beats = [line for line in err if line.startswith("pemj: preparing: ")]
    assert len(beats) >= 4, err
    assert any("the reference levels" in line for line in beats)
    ready = next(index for index, line in enumerate(err) if "ready after" in line)
    assert all(err.index(line) < ready for line in beats), "no heartbeat after the first iteration"


def test_the_time_left_follows_the_cost_model_not_the_mean_so_far():
    """An iteration costs more as the memory fills: 100 ms at memory 0 rising by 0.06 ms a sample (the 115 ->
    166 ms of a run at 5 %); the estimate projects the fill to the capacity instead of extending the mean."""
    from pemj.cli.progress import remaining_seconds

    memory = [2.0 * t for t in range(250)]  # 2 samples an iteration into a 1000-slot memory
    durations = [0.100 + 0.00006 * m for m in memory]
    left = remaining_seconds(durations, memory, 4750, 1000)
    fill = (1000 - memory[-1]) / 2
    exact = sum(0.100 + 0.00006 * min(1000, memory[-1] + 2 * k) for k in range(1, 4751))
    assert left == pytest.approx(exact, rel=0.01)
    naive = 4750 * sum(durations) / len(durations)
    assert left > 1.3 * naive and fill > 0
    assert remaining_seconds([0.1] * 20, [5.0] * 20, 100, 1000) == pytest.approx(10.0), "no fill seen: the mean"


@pytest.mark.gl
def test_a_grid_into_a_log_file_never_goes_quiet_while_it_prepares(tiny_cache, tmp_path, slow_references, capsys):
    """The grid prepares the runs' inputs once, in the driver, before any worker starts: into a log file it names
    each stage and, while a (slowed) stage runs, writes a line at least every LOG_LINE_SECONDS (shortened here)."""
    assert main(["grid", "--configs", TINY, "--seeds", "1", "--iterations", "2", "--workers", "1",
                 "--out", str(tmp_path / "grid")]) == 0
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "pemj: grid: preparing the runs' inputs, once for all runs: loading the dataset (or scanning it)"
    beats = [line for line in err if line.startswith("pemj: grid: preparing: the reference levels (")]
    assert len(beats) >= 3, err
    first_progress = next(index for index, line in enumerate(err) if "iterations (" in line)
    assert all(err.index(line) < first_progress for line in beats), "no heartbeat once the runs go"


@pytest.mark.gl
def test_grid_with_layers_a_config_on_every_experiment(tiny_cache, tmp_path):
    """``pemj grid --with FILE`` puts FILE after each experiment's own config (as ``pemj run --config EXP --config
    FILE``): the runs' config.yaml hold its values, and the experiment keeps its own file's name."""
    layered = tmp_path / "layer.yaml"
    layered.write_text("monitor:\n  min_errors_for_slope: 4\nmemory:\n  offer_probability: 0.02\n")
    assert main(["grid", "--configs", TINY, "--with", str(layered), "--seeds", "1", "--iterations", "2",
                 "--workers", "1", "--out", str(tmp_path / "grid")]) == 0
    config = build_config([str(tmp_path / "grid" / "tiny" / "seed0" / "config.yaml")])
    assert config.monitor.min_errors_for_slope == 4 and config.memory.offer_probability == 0.02
    assert config.run.iterations == 2 and config.dataset.grid_step_mm == 50.0, "the experiment's own file applies"
    record = json.loads((tmp_path / "grid" / "grid.json").read_text())
    assert record["runs"]["tiny/seed0"]["spec"]["config_files"] == [TINY, str(layered)]


def test_the_authors_config_switches_on_their_behaviours_on_top_of_an_experiment():
    """configs/authors.yaml (issue 37) after exp4 or exp7: the look-up world with the authors' flags of
    docs/fidelity.md, the experiment's own factors untouched."""
    from pemj.learning.cae import SHIPPED_DIR, weights_file

    authors = str(ROOT / "configs" / "authors.yaml")
    for experiment, greedy, fixed in (("exp4", 0.03, False), ("exp7", 0.03, True)):
        config = build_config([str(ROOT / "configs" / f"{experiment}.yaml"), authors])
        assert config.sim.world == "lookup" and config.dataset.test_draw == "authors"
        assert config.monitor.authors_switch_bug and config.monitor.authors_skip_updates_on_random
        assert config.monitor.threshold_units == "absolute" and config.monitor.min_errors_for_slope == 4
        assert config.goals.authors_two_sample_update and config.models.learning_rate == 0.001
        assert weights_file(config.cae.weights).parent == SHIPPED_DIR, "the shipped CAE it names, by file name"
        assert config.run.greedy_probability == greedy and config.goals.fixed == fixed


def test_a_shipped_cae_named_by_its_file_name_is_found_from_any_folder(tmp_path, monkeypatch):
    """cae.weights may name a CAE shipped with pemj by its file name (configs/authors.yaml does), so a shipped
    config runs outside a checkout; a path that exists wins, and a name that is neither is refused in one line."""
    from pemj.common.errors import PemjError
    from pemj.experiment.preparation import resolve
    from pemj.learning.cae import SHIPPED_DIR, weights_file

    monkeypatch.chdir(tmp_path)
    shipped = SHIPPED_DIR / build_config(["authors"]).cae.weights
    assert shipped.is_file() and weights_file(shipped.name) == shipped
    (tmp_path / shipped.name).write_bytes(shipped.read_bytes())
    assert weights_file(shipped.name) == tmp_path / shipped.name, "a file in the working folder comes first"
    (tmp_path / shipped.name).unlink()
    assert resolve(build_config(["exp4", "authors"])).cae_weights == shipped
    with pytest.raises(PemjError, match="no-such-cae.pt does not exist"):
        resolve(build_config(["exp4", "authors"], ["cae.weights=no-such-cae.pt"]))
