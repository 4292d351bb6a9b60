"""The experiment assembled from given parts, without GL: a fake-camera dataset, encoder and gantry.

These are the loop's determinism and resume guarantees again, on a machine with no offscreen GL,
and the promise that building an :class:`~pemj.loop.Experiment` does no hidden work.
"""

import dataclasses

import numpy as np
import pytest

from pemj.config import build_config
from pemj.runlog import RunLog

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
    from pemj.sim import Gantry

    return Gantry(config.sim, fake_camera=True)


def _run(config, inputs, folder, **kwargs):
    from pemj.loop import start_run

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
    from pemj.loop import resume_run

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


def test_building_an_experiment_scans_and_trains_nothing(fake_parts, monkeypatch, pemj_cache):
    import pemj.cae
    import pemj.dataset
    from pemj.loop import Experiment

    def forbidden(*args, **kwargs):
        raise AssertionError("an Experiment must not prepare its own inputs")

    monkeypatch.setattr(pemj.dataset, "ensure_dataset", forbidden)
    monkeypatch.setattr(pemj.cae, "ensure_cae", forbidden)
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
    assert auto["update_path"]["gradients"] == "autograd" and "gradients" not in hand["update_path"]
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
