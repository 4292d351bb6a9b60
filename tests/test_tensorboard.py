"""Live monitoring: TensorBoard events written by a run, read back with TensorBoard's own reader.

Written through the loop (the fake-camera parts of test_experiment_parts, no GL) and through the CLI
(``pemj run --tensorboard``, ``pemj grid --tensorboard``); the metrics are the same with and without,
and a resumed run continues the scalars with every step once. Skipped where tensorboard is not installed;
the refusal without it is in test_bad_input.
"""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("tensorboard")

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402
from tensorboard.backend.event_processing.event_file_loader import EventFileLoader  # noqa: E402
import test_experiment_parts as parts  # noqa: E402

from pemj.experiment.runlog import RunLog  # noqa: E402
from pemj.experiment.tensorboard import FOLDER, SCALARS, ScalarWriter, event_files, scalar_tags  # noqa: E402

fake_parts = parts.fake_parts
"""The fake-camera dataset, CAE and references of test_experiment_parts (a fixture: no GL)."""
ITERATIONS, CHECKPOINT_EVERY, _gantry = parts.ITERATIONS, parts.CHECKPOINT_EVERY, parts._gantry
ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "tiny.yaml")
INTERRUPT_AFTER = 25
"""Iterations done when the run is cut: past its last checkpoint, so the events run ahead of it."""
LAST_CHECKPOINT = INTERRUPT_AFTER // CHECKPOINT_EVERY * CHECKPOINT_EVERY
"""Iterations done at the checkpoint the resume starts from (20)."""


class Interrupt(Exception):
    """Stands for a kill between two checkpoints."""


def _with_tensorboard(config):
    return dataclasses.replace(config, run=dataclasses.replace(config.run, tensorboard=True))


def _run(config, inputs, folder, **kwargs):
    from pemj.experiment.loop import start_run

    return start_run(config, folder, inputs=inputs, gantry=_gantry(config), **kwargs)


def _scalars(folder: Path) -> dict[str, list[tuple[int, float]]]:
    """tag → [(step, value)] as TensorBoard shows the run (purging what a restart replaced)."""
    accumulator = EventAccumulator(str(folder), size_guidance={"scalars": 0})
    accumulator.Reload()
    return {tag: [(event.step, event.value) for event in accumulator.Scalars(tag)]
            for tag in accumulator.Tags()["scalars"]}


def _raw_steps(folder: Path) -> list[tuple[str, int]]:
    """Every (tag, step) in the event files as stored, with no purging."""
    return [(value.tag, event.step) for path in event_files(folder) for event in EventFileLoader(str(path)).Load()
            if event.HasField("summary") for value in event.summary.value]


def _assert_scalars_are_the_metrics(scalars, run_folder: Path, iterations: int):
    metrics = RunLog(run_folder).read_metrics()
    tags = scalar_tags(metrics)
    assert set(scalars) == set(tags) and set(SCALARS) < set(tags) and "goal_slope/g8" in tags
    for tag, column in tags.items():
        values = metrics[column].astype(np.float64)
        steps = [step for step, _ in scalars[tag]]
        if tag == "goal/error":
            present = np.flatnonzero(np.isfinite(values))
            assert steps == list(present), tag
            values = values[present]
        else:
            assert steps == list(range(iterations)), tag
        np.testing.assert_array_equal(np.array([value for _, value in scalars[tag]], np.float32),
                                      values.astype(np.float32), err_msg=tag)


def test_events_hold_every_scalar_of_every_row_and_leave_the_metrics_alone(fake_parts, tmp_path):
    config, inputs = fake_parts
    _run(config, inputs, tmp_path / "plain")
    info = _run(_with_tensorboard(config), inputs, tmp_path / "live")
    assert info["status"] == "finished"
    assert (tmp_path / "live" / "metrics.csv").read_bytes() == (tmp_path / "plain" / "metrics.csv").read_bytes()
    assert not event_files(tmp_path / "plain" / FOLDER)
    assert len(event_files(tmp_path / "live" / FOLDER)) == 1
    _assert_scalars_are_the_metrics(_scalars(tmp_path / "live" / FOLDER), tmp_path / "live", ITERATIONS)


def test_a_resumed_run_continues_the_scalars_with_every_step_once(fake_parts, tmp_path):
    from pemj.experiment.loop import resume_run

    config, inputs = _with_tensorboard(fake_parts[0]), fake_parts[1]
    _run(config, inputs, tmp_path / "whole")

    def cut(iteration, row):
        if iteration == INTERRUPT_AFTER:
            raise Interrupt

    with pytest.raises(Interrupt):
        _run(config, inputs, tmp_path / "cut", progress=cut)
    events = tmp_path / "cut" / FOLDER
    before = _raw_steps(events)
    assert max(step for _, step in before) == INTERRUPT_AFTER - 1, "the events ran ahead of the checkpoint"
    resume_run(tmp_path / "cut", inputs=inputs, gantry=_gantry(config))
    assert (tmp_path / "cut" / "metrics.csv").read_bytes() == (tmp_path / "whole" / "metrics.csv").read_bytes()
    files = event_files(events)
    assert len(files) == 2, "one event file per session, read in the order they were written"
    raw = _raw_steps(events)
    assert len(raw) == len(set(raw)), "the files on disk hold each step once"
    first_session = {step for _, step in _raw_steps_of(files[0])}
    assert max(first_session) == LAST_CHECKPOINT - 1, "the first session's file is cut at the checkpoint"
    whole = _scalars(tmp_path / "whole" / FOLDER)
    assert _scalars(events) == whole
    _assert_scalars_are_the_metrics(whole, tmp_path / "whole", ITERATIONS)


def _raw_steps_of(path: Path) -> list[tuple[str, int]]:
    return [(value.tag, event.step) for event in EventFileLoader(str(path)).Load()
            if event.HasField("summary") for value in event.summary.value]


def test_a_restart_marker_makes_tensorboard_forget_steps_past_the_checkpoint(tmp_path):
    """What a TensorBoard already showing a run sees: the old session's steps past the checkpoint, then
    the new session, which starts with purge_step at the checkpoint."""
    from torch.utils.tensorboard import SummaryWriter

    folder = tmp_path / FOLDER
    old = SummaryWriter(str(folder))
    for step in range(8):
        old.add_scalar("mse/forward", 1.0, step)
    old.close()
    old_file = event_files(folder)[0]
    ahead = old_file.read_bytes()
    writer = ScalarWriter(tmp_path)
    for step in range(5, 10):
        writer.progress(step + 1, {"iteration": step, "forward_mse": 2.0})
    writer.close()
    old_file.write_bytes(ahead)  # as it stood when a live TensorBoard read it, before the resume cut it
    assert _scalars(folder)["mse/forward"] == [(step, 1.0) for step in range(5)] + [(s, 2.0) for s in range(5, 10)]


def test_a_record_cut_short_by_a_kill_is_dropped_at_the_resume(tmp_path):
    writer = ScalarWriter(tmp_path)
    for step in range(6):
        writer.progress(step + 1, {"iteration": step, "forward_mse": float(step)})
    writer.close()
    path = event_files(tmp_path / FOLDER)[0]
    path.write_bytes(path.read_bytes()[:-7])
    writer = ScalarWriter(tmp_path)
    writer.progress(5, {"iteration": 4, "forward_mse": 40.0})
    writer.close()
    assert _scalars(tmp_path / FOLDER)["mse/forward"] == [(0, 0.0), (1, 1.0), (2, 2.0), (3, 3.0), (4, 40.0)]
    assert not [p for p in (tmp_path / FOLDER).iterdir() if p.name.startswith(".")], "no temporary file left"


def test_a_restart_from_iteration_0_replaces_every_earlier_file(tmp_path):
    for value in (1.0, 2.0):
        writer = ScalarWriter(tmp_path)
        for step in range(3):
            writer.progress(step + 1, {"iteration": step, "forward_mse": value})
        writer.close()
    assert len(event_files(tmp_path / FOLDER)) == 1
    assert _scalars(tmp_path / FOLDER)["mse/forward"] == [(0, 2.0), (1, 2.0), (2, 2.0)]


def _pemj(*args, cwd, timeout=600):
    result = subprocess.run([sys.executable, "-m", "pemj", *args], cwd=cwd, capture_output=True, text=True,
                            timeout=timeout, env=os.environ.copy())
    assert result.returncode == 0, result.stderr[-3000:]
    return result


@pytest.mark.gl
@pytest.mark.slow
def test_cli_run_with_tensorboard_and_the_cpu_device(tmp_path, tiny_cache):
    from pemj.common.config import build_config
    from pemj.experiment.loop import start_run

    out = tmp_path / "live"
    _pemj("run", "--config", TINY, "--iterations", "12", "--tensorboard", "--device", "cpu", "--out", str(out),
          "--no-plots", cwd=tmp_path)
    start_run(build_config([TINY], ["run.iterations=12"]), tmp_path / "plain")
    assert (out / "metrics.csv").read_bytes() == (tmp_path / "plain" / "metrics.csv").read_bytes()
    assert RunLog(out).read_config()["run"]["tensorboard"] is True
    info = json.loads((out / "run.json").read_text())
    assert info["cae"]["device"] == "cpu" and info["cae"]["encode_device"] == "cpu"
    assert json.loads((tmp_path / "plain" / "run.json").read_text())["cae"]["device"] == "auto"
    _assert_scalars_are_the_metrics(_scalars(out / FOLDER), out, 12)


@pytest.mark.gl
@pytest.mark.slow
def test_cli_grid_with_tensorboard_writes_one_run_per_folder(tmp_path, tiny_cache):
    from tensorboard.backend.event_processing.event_multiplexer import EventMultiplexer

    out = tmp_path / "grid"
    _pemj("grid", "--configs", TINY, "--seeds", "2", "--iterations", "4", "--workers", "1", "--tensorboard",
          "--out", str(out), cwd=tmp_path)
    multiplexer = EventMultiplexer()
    multiplexer.AddRunsFromDirectory(str(out))
    multiplexer.Reload()
    runs = {run: multiplexer.GetAccumulator(run) for run in multiplexer.Runs()}
    assert set(runs) == {f"tiny/seed{seed}" for seed in (0, 1)}, "runs named by experiment and seed"
    for run, accumulator in runs.items():
        assert [event.step for event in accumulator.Scalars("mse/forward")] == [0, 1, 2, 3], run


def test_the_config_hyperparameters_and_images_reach_tensorboard(fake_parts, tmp_path):
    from tensorboard.backend.event_processing.plugin_event_multiplexer import EventMultiplexer
    from tensorboard.plugins.hparams import plugin_data_pb2

    config, inputs = _with_tensorboard(fake_parts[0]), fake_parts[1]
    _run(config, inputs, tmp_path / "exp9" / "seed0")
    folder = tmp_path / "exp9" / "seed0"
    accumulator = EventAccumulator(str(folder), size_guidance={"tensors": 0, "images": 0})
    accumulator.Reload()
    text = accumulator.Tensors("config/text_summary")[0].tensor_proto.string_val[0].decode()
    assert text.startswith("```yaml") and "threshold_units" in text
    images = accumulator.Tags()["images"]
    assert "camera/latest" in images and "exploration/visits" in images
    assert [event.step for event in accumulator.Images("exploration/visits")] == [9, 19, 29]
    multiplexer = EventMultiplexer()
    multiplexer.AddRunsFromDirectory(str(tmp_path))
    multiplexer.Reload()
    content = multiplexer.PluginRunToTagToContent("hparams")
    run = "exp9/seed0"
    data = plugin_data_pb2.HParamsPluginData.FromString(content[run]["_hparams_/session_start_info"])
    hparams = data.session_start_info.hparams
    assert hparams["experiment"].string_value == "exp9" and hparams["run.seed"].number_value == 0
    assert hparams["goals.fixed"].bool_value is False
