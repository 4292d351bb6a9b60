"""The experiment assembled from given parts, without GL: a fake-camera dataset, encoder and gantry.

These are the loop's determinism and resume guarantees again, on a machine with no offscreen GL,
and the promise that building an :class:`~pemj.experiment.loop.Experiment` does no hidden work.
"""

import dataclasses

import numpy as np
import pytest

from pemj.common.config import build_config
from pemj.experiment.runlog import RunLog

SMALL_GRID_MAX_MM = 60.0
SMALL_TEST_SIZE = 20
"""The small grid and test set of conftest's ``fake_dataset``; the run's motor range is the grid's."""
ITERATIONS = 30
CHECKPOINT_EVERY = 10
INTERRUPT_AT = 20


class Interrupt(Exception):
    """Stands for a kill between two checkpoints."""


@pytest.fixture(scope="module")
def fake_parts(fake_run_inputs):
    """(config, inputs): the small fake-camera scan, a 1-epoch CAE trained on it, references without
    the offline F."""
    config = build_config([], [f"run.iterations={ITERATIONS}", f"run.checkpoint_every={CHECKPOINT_EVERY}",
                               "run.video_frames=3", "cae.epochs=1", f"sim.motor_range_mm={SMALL_GRID_MAX_MM}",
                               f"dataset.grid_max_mm={SMALL_GRID_MAX_MM}", f"dataset.test_size={SMALL_TEST_SIZE}"])
    return config, fake_run_inputs(config)


def _gantry(config):
    from pemj.world.sim import Gantry

    return Gantry(config.sim, fake_camera=True)


def _run(config, inputs, folder, **kwargs):
    from pemj.experiment.loop import start_run

    return start_run(config, folder, inputs=inputs, gantry=_gantry(config), **kwargs)


def test_same_seed_same_bytes_without_gl(fake_parts, tmp_path):
    config, inputs = fake_parts
    info = _run(config, inputs, tmp_path / "a")
    _run(config, inputs, tmp_path / "b")
    assert info["status"] == "finished" and info["iterations_done"] == ITERATIONS
    assert (tmp_path / "a" / "metrics.csv").read_bytes() == (tmp_path / "b" / "metrics.csv").read_bytes()
    other = dataclasses.replace(config, run=dataclasses.replace(config.run, seed=1))
    _run(other, inputs, tmp_path / "c")
    assert (tmp_path / "a" / "metrics.csv").read_bytes() != (tmp_path / "c" / "metrics.csv").read_bytes()


def test_checkpoint_events_and_a_resume_match_an_uninterrupted_run(fake_parts, tmp_path):
    from pemj.experiment.loop import resume_run

    config, inputs = fake_parts
    _run(config, inputs, tmp_path / "whole")
    seen = []

    def interrupt(iteration):
        seen.append(iteration)
        if iteration == INTERRUPT_AT:
            raise Interrupt

    with pytest.raises(Interrupt):
        _run(config, inputs, tmp_path / "cut", on_checkpoint=interrupt)
    assert seen == [10, 20]
    log = RunLog(tmp_path / "cut")
    assert log.read_info()["status"] == "failed" and log.phase() == "failed"
    after = []
    info = resume_run(tmp_path / "cut", inputs=inputs, gantry=_gantry(config), on_checkpoint=after.append)
    assert after == [30], "the resume starts from the checkpoint at 20 and checkpoints at the end"
    assert info["status"] == "finished" and info["resumed"] == 1 and info["error"] is None
    assert log.phase() == "finished"
    assert (tmp_path / "cut" / "metrics.csv").read_bytes() == (tmp_path / "whole" / "metrics.csv").read_bytes()


def _cut_at(config, inputs, folder):
    """A run stopped after its checkpoint at :data:`INTERRUPT_AT` (as a kill would leave it)."""
    def interrupt(iteration):
        if iteration == INTERRUPT_AT:
            raise Interrupt

    with pytest.raises(Interrupt):
        _run(config, inputs, folder, on_checkpoint=interrupt)


def test_a_checkpoint_of_another_run_or_with_its_iteration_edited_is_refused_in_one_line(fake_parts, tmp_path):
    from pemj.common.errors import PemjError
    from pemj.experiment.loop import resume_run

    config, inputs = fake_parts
    other = dataclasses.replace(config, run=dataclasses.replace(config.run, seed=5))
    _cut_at(config, inputs, tmp_path / "ours")
    _cut_at(other, inputs, tmp_path / "theirs")
    ours = (tmp_path / "ours" / "checkpoint.npz").read_bytes()
    (tmp_path / "ours" / "checkpoint.npz").write_bytes((tmp_path / "theirs" / "checkpoint.npz").read_bytes())
    with pytest.raises(PemjError, match="does not belong to this run .*another config or seed"):
        resume_run(tmp_path / "ours", inputs=inputs, gantry=_gantry(config))
    log = RunLog(tmp_path / "ours")
    (tmp_path / "ours" / "checkpoint.npz").write_bytes(ours)
    state = log.load_checkpoint()
    state["iteration"] = INTERRUPT_AT - CHECKPOINT_EVERY  # a valid checkpoint whose iteration was edited
    arrays = {}
    from pemj.experiment import runlog
    tree = runlog._encode({"format": runlog.CHECKPOINT_FORMAT,
                           "run_identity": log.identity(INTERRUPT_AT), **state}, arrays)
    import io

    buffer = io.BytesIO()
    np.savez(buffer, **arrays, **{runlog._TREE_KEY: np.array(__import__("json").dumps(tree))})
    (tmp_path / "ours" / "checkpoint.npz").write_bytes(buffer.getvalue())
    with pytest.raises(PemjError, match=f"says iteration {INTERRUPT_AT - CHECKPOINT_EVERY} but was written at "
                                        f"iteration {INTERRUPT_AT}"):
        resume_run(tmp_path / "ours", inputs=inputs, gantry=_gantry(config))
    (tmp_path / "ours" / "checkpoint.npz").write_bytes(ours)
    rows = (tmp_path / "ours" / "metrics.csv").read_text().splitlines(keepends=True)
    rows[3] = rows[3].replace(",", ",1", 1)
    (tmp_path / "ours" / "metrics.csv").write_text("".join(rows))
    with pytest.raises(PemjError, match="first 20 rows are not the ones the checkpoint was written after: "
                                        "metrics.csv was edited or damaged"):
        resume_run(tmp_path / "ours", inputs=inputs, gantry=_gantry(config))
    for cut in (20, 7):  # cut inside row 20 or row 7: 19 or 6 whole rows before the checkpoint's 20
        (tmp_path / "ours" / "metrics.csv").write_text("".join(rows[:cut]) + rows[cut][:5])
        with pytest.raises(PemjError, match=f"metrics.csv holds {cut - 1} whole rows and the checkpoint was "
                                            "written after 20: metrics.csv was cut or damaged"):
            resume_run(tmp_path / "ours", inputs=inputs, gantry=_gantry(config))


def test_a_resume_starts_from_the_checkpoint_even_when_run_json_lags_and_clears_stale_temporaries(fake_parts,
                                                                                                     tmp_path):
    """A kill between the checkpoint's rename and run.json's leaves run.json one checkpoint behind: the resume
    (and what it says) starts from the checkpoint; partial .tmp files of a killed writer are removed."""
    from pemj.experiment.loop import resume_run

    config, inputs = fake_parts
    _run(config, inputs, tmp_path / "whole")
    folder = tmp_path / "cut"
    _cut_at(config, inputs, folder)
    log = RunLog(folder)
    log.update_info(iterations_done=INTERRUPT_AT - CHECKPOINT_EVERY)
    assert log.checkpoint_iteration() == INTERRUPT_AT
    stale = folder / ".checkpoint.npz.x1y2.tmp"
    stale.write_bytes(b"partial")
    info = resume_run(folder, inputs=inputs, gantry=_gantry(config))
    assert info["status"] == "finished" and not stale.exists()
    assert (folder / "metrics.csv").read_bytes() == (tmp_path / "whole" / "metrics.csv").read_bytes()


def test_building_an_experiment_scans_and_trains_nothing(fake_parts, monkeypatch, pemj_cache):
    import pemj.learning.cae
    import pemj.world.dataset
    from pemj.experiment.loop import Experiment

    def forbidden(*args, **kwargs):
        raise AssertionError("an Experiment must not prepare its own inputs")

    monkeypatch.setattr(pemj.world.dataset, "ensure_dataset", forbidden)
    monkeypatch.setattr(pemj.learning.cae, "ensure_cae", forbidden)
    config, inputs = fake_parts
    experiment = Experiment(config, inputs, _gantry(config))
    try:
        row = experiment.step()
    finally:
        experiment.close()
    assert row["iteration"] == 0 and experiment.iteration == 1
    assert not pemj_cache.exists() or not any(pemj_cache.iterdir()), "nothing written to the cache"


def test_autograd_gradients_run_end_to_end_and_are_recorded(fake_parts, tmp_path):
    config, inputs = fake_parts
    hand = _run(config, inputs, tmp_path / "hand")
    auto_config = dataclasses.replace(config, models=dataclasses.replace(config.models, gradients="autograd"))
    auto = _run(auto_config, inputs, tmp_path / "auto")
    assert auto["update_path"]["kind"] == "autograd" and hand["update_path"]["kind"] == "compiled-epoch"
    a, b = RunLog(tmp_path / "hand").read_metrics(), RunLog(tmp_path / "auto").read_metrics()
    assert a["forward_mse"][1:] == pytest.approx(b["forward_mse"][1:], rel=1e-3)
    assert RunLog(tmp_path / "auto").read_config()["models"]["gradients"] == "autograd"


def test_run_json_counts_the_work_per_iteration(fake_parts, tmp_path):
    config, inputs = fake_parts
    info = _run(config, inputs, tmp_path / "run")
    work = info["work_per_iteration"]
    metrics = RunLog(tmp_path / "run").read_metrics()
    assert work["iterations_counted"] == ITERATIONS
    assert work["move_samples"] == pytest.approx(np.mean(metrics["samples"]), abs=0.01)
    recent = config.models.recent_samples
    assert min(recent, min(metrics["samples"])) <= work["frames_rendered"] <= work["move_samples"]
    memory = np.asarray(metrics["memory_size"], dtype=float)
    assert memory.mean() < work["training_samples"] <= recent + memory.max()


@pytest.fixture
def ctrl_c_as_a_terminal_sends_it():
    """SIGINT with Python's default handler for the test (a background pytest inherits it ignored)."""
    import signal

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_a_ctrl_c_is_recorded_and_raised_between_iterations(ctrl_c_as_a_terminal_sends_it):
    import os
    import signal

    from pemj.experiment.loop import InterruptAtIterationEnd

    with InterruptAtIterationEnd() as interrupt:
        interrupt.check()
        os.kill(os.getpid(), signal.SIGINT)  # the handler records it; nothing is raised here
        assert interrupt.requested
        with pytest.raises(KeyboardInterrupt):
            interrupt.check()
        with pytest.raises(KeyboardInterrupt):  # a second Ctrl-C interrupts at once
            os.kill(os.getpid(), signal.SIGINT)
            sum(range(1000))
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler, "the handler is put back"
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with InterruptAtIterationEnd():
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN, "an ignored SIGINT stays ignored"


def test_a_ctrl_c_that_a_library_swallows_still_stops_the_run(fake_parts, tmp_path, monkeypatch,
                                                               ctrl_c_as_a_terminal_sends_it):
    """The interrupt comes while a library runs that would catch KeyboardInterrupt and go on (C code that
    calls back into Python and clears errors); the run stops at the end of that iteration all the same."""
    import os
    import signal

    from pemj.experiment.loop import Experiment, resume_run

    config, inputs = fake_parts
    original = Experiment.step

    def step_with_a_swallowing_library(self):
        if self.iteration == INTERRUPT_AT + 3:
            try:
                os.kill(os.getpid(), signal.SIGINT)
                sum(range(1000))  # bytecode runs: the default handler would raise here
            except KeyboardInterrupt:
                pass
        return original(self)

    monkeypatch.setattr(Experiment, "step", step_with_a_swallowing_library)
    with pytest.raises(KeyboardInterrupt):
        _run(config, inputs, tmp_path / "cut")
    log = RunLog(tmp_path / "cut")
    info = log.read_info()
    assert info["status"] == "interrupted" and "pemj run --resume" in info["error"]
    assert len((tmp_path / "cut" / "metrics.csv").read_text().splitlines()) == 1 + INTERRUPT_AT + 4, \
        "the iteration under way when Ctrl-C came was finished and logged, no further one started"
    monkeypatch.setattr(Experiment, "step", original)
    _run(config, inputs, tmp_path / "whole")
    assert resume_run(tmp_path / "cut", inputs=inputs, gantry=_gantry(config))["status"] == "finished"
    assert (tmp_path / "cut" / "metrics.csv").read_bytes() == (tmp_path / "whole" / "metrics.csv").read_bytes()


def test_run_json_records_the_preparation_stage_times_and_is_created_at_the_start(fake_parts, tmp_path,
                                                                                   monkeypatch):
    """run.json's ``stage_times_s`` has the dataset, CAE and reference stages' seconds (prepare's), ``created`` is
    the call's start (before the preparation), and the CLI adds ``figures_s`` (tests/test_cli.py)."""
    import datetime
    import time

    import pemj.experiment.preparation
    from pemj.experiment.loop import start_run

    config, inputs = fake_parts
    real = pemj.experiment.preparation.prepare

    def slow_prepare(resolved, preparation=None):
        time.sleep(1.2)
        return dataclasses.replace(inputs, stage_seconds={"dataset": 1.2, "cae": 0.0, "references": 0.0})

    monkeypatch.setattr(pemj.experiment.preparation, "prepare", slow_prepare)
    monkeypatch.setattr("pemj.experiment.loop.prepare", slow_prepare)
    began = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0)
    info = start_run(config, tmp_path / "run", gantry=_gantry(config))
    assert info["stage_times_s"] == {"dataset": 1.2, "cae": 0.0, "references": 0.0}
    created = datetime.datetime.fromisoformat(info["created"])
    assert began <= created <= began + datetime.timedelta(seconds=1), "created when the call began, not after"
    assert real is not slow_prepare
