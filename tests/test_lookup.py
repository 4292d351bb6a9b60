"""The authors' look-up world (pemj.world.lookup, AC §2.3): its path and rounding on hand-made cases, a run in it that
is deterministic and resumes bit for bit, a run that needs no GL, a JPEG folder written by ``pemj dataset``
and run on through the CLI, and the refusal of photographs in the gantry world."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pemj.common.config import SimConfig, build_config, config_from_dict
from pemj.world.dataset import Dataset
from pemj.common.errors import PemjError
from pemj.world.lookup import LookupWorld, bresenham_line, round_to_grid, truncate_mm
from pemj.experiment.runlog import RunLog

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "tiny.yaml")
SMALL_GRID_MAX_MM = 60.0
SMALL_TEST_SIZE = 20
"""conftest's ``fake_dataset``: 0..60 mm at 5 mm; the runs' motor range is the grid's."""
ITERATIONS = 30
CHECKPOINT_EVERY = 10
INTERRUPT_AT = 20
SMALL_RUN = [f"run.iterations={ITERATIONS}", f"run.checkpoint_every={CHECKPOINT_EVERY}", "run.video_frames=3",
             "cae.epochs=1", f"sim.motor_range_mm={SMALL_GRID_MAX_MM}", f"dataset.grid_max_mm={SMALL_GRID_MAX_MM}",
             f"dataset.test_size={SMALL_TEST_SIZE}", "sim.world=lookup"]


def _line(start, end) -> list[tuple[int, int]]:
    return [tuple(point) for point in bresenham_line(start, end).tolist()]


def _stepwise_line(start, end) -> list[tuple[int, int]]:
    """The line as AC §2.3 and :func:`bresenham_line`'s docstring describe it, one point at a time."""
    (x0, y0), (x1, y1) = start, end
    steep = abs(y1 - y0) > abs(x1 - x0)
    if steep:
        x0, y0, x1, y1 = y0, x0, y1, x1
    reverse = x0 > x1
    if reverse:
        x0, y0, x1, y1 = x1, y1, x0, y0
    error, y, points = (x1 - x0) // 2, y0, []
    for x in range(x0, x1 + 1):
        points.append((y, x) if steep else (x, y))
        error -= abs(y1 - y0)
        if error < 0:
            y += 1 if y0 < y1 else -1
            error += x1 - x0
    return points[::-1] if reverse else points


# --- the path and the rounding, by hand -------------------------------------------------------------------

LINES = [
    ((0, 0), (5, 2), [(0, 0), (1, 0), (2, 1), (3, 1), (4, 2), (5, 2)]),
    ((5, 2), (0, 0), [(5, 2), (4, 2), (3, 1), (2, 1), (1, 0), (0, 0)]),
    ((0, 0), (2, 5), [(0, 0), (0, 1), (1, 2), (1, 3), (2, 4), (2, 5)]),
    ((2, 5), (0, 0), [(2, 5), (2, 4), (1, 3), (1, 2), (0, 1), (0, 0)]),
    ((0, 5), (5, 3), [(0, 5), (1, 5), (2, 4), (3, 4), (4, 3), (5, 3)]),
    ((0, 0), (2, 1), [(0, 0), (1, 0), (2, 1)]),
    ((2, 1), (0, 0), [(2, 1), (1, 0), (0, 0)]),
    ((0, 1), (2, 0), [(0, 1), (1, 1), (2, 0)]),
    ((3, 3), (3, 3), [(3, 3)]),
    ((7, 2), (7, 6), [(7, 2), (7, 3), (7, 4), (7, 5), (7, 6)]),
    ((7, 6), (7, 2), [(7, 6), (7, 5), (7, 4), (7, 3), (7, 2)]),
    ((4, 0), (0, 0), [(4, 0), (3, 0), (2, 0), (1, 0), (0, 0)]),
    ((0, 0), (3, 3), [(0, 0), (1, 1), (2, 2), (3, 3)]),
    ((3, 0), (0, 3), [(3, 0), (2, 1), (1, 2), (0, 3)]),
    ((0, 0), (1, 7), [(0, 0), (0, 1), (0, 2), (0, 3), (1, 4), (1, 5), (1, 6), (1, 7)]),
]
"""(start, end, points): shallow, reversed, steep, steep reversed, falling, the half-way tie of (0, 0) → (2, 1)
and its reverse and mirror, zero length, vertical both ways, horizontal backwards, diagonals, very steep."""


@pytest.mark.parametrize("start, end, points", LINES)
def test_bresenham_line_by_hand(start, end, points):
    assert _line(start, end) == points
    assert bresenham_line(start, end).dtype == np.int64


def test_bresenham_line_keeps_its_promises_on_random_lines():
    rng = np.random.default_rng(0)
    for _ in range(3000):
        start, end = (tuple(int(v) for v in rng.integers(0, 751, 2)) for _ in range(2))
        points = bresenham_line(start, end)
        assert _line(start, end) == _stepwise_line(start, end)
        assert len(points) == max(abs(end[0] - start[0]), abs(end[1] - start[1])) + 1
        assert tuple(points[0]) == start and tuple(points[-1]) == end
        assert np.all(np.abs(np.diff(points, axis=0)) <= 1), "one mm per step on each axis"
        assert _line(end, start) == _line(start, end)[::-1], "a line and its reverse hold the same points"


@pytest.mark.parametrize("step, values, rounded", [
    (5.0, [0, 1, 2, 3, 4, 5, 747, 748, 750], [0, 0, 0, 5, 5, 5, 745, 750, 750]),
    (5.0, [2.5, 7.5, 12.5, -2.5, 2.4999], [5, 10, 15, 0, 0]),
    (50.0, [24, 25, 26, 74, 75, 375, 725, 750], [0, 50, 50, 50, 100, 400, 750, 750]),
])
def test_round_to_grid_is_nearest_with_ties_up(step, values, rounded):
    assert round_to_grid(values, step).tolist() == [float(value) for value in rounded]


def test_truncation_is_towards_zero_as_int():
    assert truncate_mm([[12.9, 0.99], [750.0, 749.9999]]).tolist() == [[12, 0], [750, 749]]


# --- the world on a hand-made dataset ---------------------------------------------------------------------

def _grid_dataset(step: float, last: float) -> Dataset:
    """Frames numbered by their grid index (frame k is all k mod 256), in pemj's grid order ix · n + iy."""
    axis = np.arange(0.0, last + step / 2, step)
    grid = np.array([(x, y) for x in axis for y in axis])
    frames = np.broadcast_to((np.arange(len(grid)) % 256).astype(np.uint8)[:, None, None], (len(grid), 64, 64))
    return Dataset(frames=frames.copy(), positions_mm=grid.copy(), grid_mm=grid, test_indices=np.arange(5))


def test_moves_follow_the_authors_path_and_look_up_the_frames():
    dataset = _grid_dataset(5.0, SMALL_GRID_MAX_MM)
    world = LookupWorld(SimConfig(motor_range_mm=SMALL_GRID_MAX_MM), dataset, 5.0)
    assert world.position_mm.tolist() == [0.0, 0.0], "the authors' start"
    move = world.move([0.2, 0.1])
    assert np.array_equal(move.points_mm, bresenham_line((0, 0), (12, 6))) and len(move) == 13
    assert np.array_equal(move.positions_mm, round_to_grid(move.points_mm, 5.0))
    assert move.positions_mm[-1].tolist() == [10.0, 5.0] and move.settled
    assert np.array_equal(move.positions, move.positions_mm / SMALL_GRID_MAX_MM)
    n = 13
    expected = (move.positions_mm[:, 0] / 5).astype(int) * n + (move.positions_mm[:, 1] / 5).astype(int)
    assert np.array_equal(move.dataset_indices, expected)
    assert np.array_equal(world.render_states(move, [0, 5, 12]), dataset.frames[expected[[0, 5, 12]]])

    again = world.move([0.21, 0.1])  # 12.6 mm: the same whole mm, so a zero-length move of one sample
    assert len(again) == 1 and again.positions_mm.tolist() == [[10.0, 5.0]]
    assert world.position_mm.tolist() == pytest.approx([12.6, 6.0]), "the next start is the untruncated command"
    back = world.move([0.0, 0.0])
    assert np.array_equal(back.points_mm, move.points_mm[::-1]), "truncated 12.6 mm → 12 mm, then the reverse line"
    clamped = world.move([-0.5, 3.0])
    assert clamped.target_mm.tolist() == [0.0, 60.0] and clamped.points_mm[-1].tolist() == [0, 60]


def test_samples_per_move_and_ties_on_a_coarse_grid():
    world = LookupWorld(SimConfig(), _grid_dataset(50.0, 750.0), 50.0)
    assert len(world.move([1.0, 0.0])) == 751, "a 750 mm move gives 751 samples, the first one the start"
    world.reset()
    half = world.move([0.5, 0.0])
    assert half.points_mm[-1].tolist() == [375, 0] and half.positions_mm[-1].tolist() == [400.0, 0.0], "375 ties up"
    assert half.positions_mm[25].tolist() == [50.0, 0.0] and half.positions_mm[24].tolist() == [0.0, 0.0]


def test_command_conversion_is_the_gantrys():
    from pemj.world.sim import Gantry

    dataset = _grid_dataset(5.0, 785.0)
    world = LookupWorld(SimConfig(), dataset, 5.0)
    commands = np.random.default_rng(1).uniform(-0.3, 1.3, size=(200, 2))
    with Gantry(SimConfig(), render=False) as gantry:
        for command in commands:
            assert np.array_equal(world.normalised_to_mm(command), gantry.normalised_to_mm(command))
        assert np.array_equal(world.mm_to_normalised(commands * 750), gantry.mm_to_normalised(commands * 750))


def test_a_dataset_the_world_cannot_use_is_refused():
    dataset = _grid_dataset(5.0, SMALL_GRID_MAX_MM)
    with pytest.raises(PemjError, match="is not on the 10 mm grid; set dataset.grid_step_mm"):
        LookupWorld(SimConfig(motor_range_mm=SMALL_GRID_MAX_MM), dataset, 10.0)
    with pytest.raises(PemjError, match=r"no frame at \(0, 65\) mm, which the look-up world reaches"):
        LookupWorld(SimConfig(motor_range_mm=SMALL_GRID_MAX_MM + 5), dataset, 5.0)
    doubled = Dataset(frames=np.concatenate([dataset.frames, dataset.frames[:1]]),
                      positions_mm=np.concatenate([dataset.grid_mm, dataset.grid_mm[:1]]),
                      grid_mm=np.concatenate([dataset.grid_mm, dataset.grid_mm[:1]]), test_indices=np.arange(3))
    with pytest.raises(PemjError, match=r"two frames at \(0, 0\) mm"):
        LookupWorld(SimConfig(motor_range_mm=SMALL_GRID_MAX_MM), doubled, 5.0)
    world = LookupWorld(SimConfig(motor_range_mm=SMALL_GRID_MAX_MM), dataset, 5.0)
    with pytest.raises(PemjError, match="was it saved in the gantry world"):
        world.restore(np.zeros(40))


# --- runs in the look-up world ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def lookup_parts(fake_run_inputs):
    """(config, inputs): the small fake-camera scan, a 1-epoch CAE on it, references without the offline F."""
    config = build_config([], SMALL_RUN)
    return config, fake_run_inputs(config)


class Interrupt(Exception):
    """Stands for a kill between two checkpoints."""


def test_a_lookup_run_is_deterministic_and_resumes_bit_for_bit(lookup_parts, tmp_path):
    from pemj.experiment.loop import resume_run, start_run

    config, inputs = lookup_parts
    info = start_run(config, tmp_path / "a", inputs=inputs)
    start_run(config, tmp_path / "b", inputs=inputs)
    assert info["status"] == "finished" and info["world"] == "lookup"
    metrics = (tmp_path / "a" / "metrics.csv").read_bytes()
    assert metrics == (tmp_path / "b" / "metrics.csv").read_bytes()
    rows = RunLog(tmp_path / "a").read_metrics()
    first_target = np.trunc(np.array([rows["command_x"][0], rows["command_y"][0]]) * SMALL_GRID_MAX_MM)
    assert rows["samples"][0] == first_target.max() + 1, "from (0, 0): max(|Δx|, |Δy|) + 1 samples"
    assert np.all(rows["settled"] == 1)
    on_grid = np.stack([rows["position_x"], rows["position_y"]], axis=1) * SMALL_GRID_MAX_MM
    assert np.allclose(on_grid, np.round(on_grid / 5) * 5), "every sample sits on the 5 mm grid"

    def interrupt(iteration):
        if iteration == INTERRUPT_AT:
            raise Interrupt

    with pytest.raises(Interrupt):
        start_run(config, tmp_path / "cut", inputs=inputs, on_checkpoint=interrupt)
    resumed = resume_run(tmp_path / "cut", inputs=inputs)
    assert resumed["status"] == "finished" and resumed["resumed"] == 1
    assert (tmp_path / "cut" / "metrics.csv").read_bytes() == metrics


def test_the_lookup_run_differs_from_the_gantry_run(lookup_parts, tmp_path):
    import dataclasses

    from pemj.experiment.loop import start_run
    from pemj.world.sim import Gantry

    config, inputs = lookup_parts
    start_run(config, tmp_path / "lookup", inputs=inputs)
    gantry_config = dataclasses.replace(config, sim=dataclasses.replace(config.sim, world="gantry"))
    info = start_run(gantry_config, tmp_path / "gantry", inputs=inputs,
                     gantry=Gantry(gantry_config.sim, fake_camera=True))
    assert info["world"] == "gantry"
    lookup, gantry = (RunLog(tmp_path / name).read_metrics() for name in ("lookup", "gantry"))
    assert lookup["forward_mse"][0] == gantry["forward_mse"][0], "the same inputs, the same first test MSE"
    assert not np.array_equal(lookup["samples"], gantry["samples"])


NO_GL = ("import sys\n"
         "from pemj.world import gl\n"
         "gl.probe = lambda name: 'simulated failure'\n"
         "from pemj.cli import main\n"
         "status = main(sys.argv[1:])\n"
         "print('MUJOCO', 'mujoco' in sys.modules)\n"
         "raise SystemExit(status)\n")
"""``pemj`` on a machine where no GL backend works."""


@pytest.mark.parametrize("source", ["dataset.path", "dataset.authors_folder"])
def test_a_lookup_run_on_a_dataset_file_or_folder_needs_no_gl(fake_dataset, tmp_path, source):
    from pemj.world.dataset import save_dataset, write_jpeg_folder

    if source == "dataset.path":
        data = save_dataset(fake_dataset, tmp_path / "data.npz")
    else:
        data = write_jpeg_folder(fake_dataset, tmp_path / "jpegs")
    env = {key: value for key, value in os.environ.items() if key not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env["PEMJ_CACHE"] = str(tmp_path / "cache")
    sets = [item for assignment in [*SMALL_RUN, "run.iterations=12", f"{source}={data}", "run.reference_updates=5"]
            for item in ("--set", assignment)]
    command = [sys.executable, "-c", NO_GL, "run", *sets, "--no-plots"]
    result = subprocess.run([*command, "--out", str(tmp_path / "run")], env=env, capture_output=True, text=True,
                            timeout=600, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "MUJOCO False" in result.stdout, "a look-up run on a dataset file or folder never loads mujoco"
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["world"] == "lookup" and info["gl_backend"] is None and info["iterations_done"] == 12

    gantry = subprocess.run([*command, "--set", "sim.world=gantry", "--out", str(tmp_path / "gantry")], env=env,
                            capture_output=True, text=True, timeout=600, cwd=tmp_path)
    lines = gantry.stderr.strip().splitlines()
    why = "libosmesa6" if source == "dataset.path" else "holds photographs"
    assert gantry.returncode == 2 and len(lines) == 1 and why in lines[0], gantry.stderr
    assert not (tmp_path / "gantry").exists()


def _pemj(*argv: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pemj", *argv], cwd=cwd, capture_output=True, text=True, timeout=900)


@pytest.mark.gl
def test_a_jpeg_folder_round_trip_runs_in_the_lookup_world(tiny_cache, tmp_path):
    """`pemj dataset --jpeg-folder` writes the authors' layout; it reads back onto the same grid and test set,
    and `pemj run` takes it through 100 iterations in the look-up world."""
    from pemj.world.dataset import load_dataset, read_jpeg_folder

    config = build_config([TINY])
    written = _pemj("dataset", "--config", TINY, "--out", str(tmp_path / "tiny.npz"), "--jpeg-folder",
                    str(tmp_path / "jpegs"), cwd=tmp_path)
    assert written.returncode == 0, written.stderr
    scan = load_dataset(tmp_path / "tiny.npz")
    back = read_jpeg_folder(tmp_path / "jpegs", config.dataset)
    assert np.array_equal(back.grid_mm, scan.grid_mm) and np.array_equal(back.test_indices, scan.test_indices)
    difference = np.abs(back.frames.astype(int) - scan.frames.astype(int))
    assert difference.mean() < 2.0 and difference.max() <= 40, "JPEG at quality 95: close, not equal"

    run = _pemj("run", "--config", TINY, "--set", "sim.world=lookup", "--set",
                f"dataset.authors_folder={tmp_path / 'jpegs'}", "--iterations", "100", "--out", str(tmp_path / "run"),
                "--no-plots", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["world"] == "lookup" and info["status"] == "finished" and info["iterations_done"] == 100
    assert info["dataset_scene_hash"] is None, "the frames came from the folder, not a scan"
    assert len(RunLog(tmp_path / "run").read_metrics()["iteration"]) == 100
    progress = [line for line in run.stderr.splitlines() if line.startswith("pemj: iteration ")]
    assert progress and progress[-1].startswith("pemj: iteration 100/100 (100%) in the lookup world")


@pytest.mark.gl
@pytest.mark.parametrize("world", ["gantry", "lookup"])
def test_bench_loop_measures_either_world(tiny_cache, world, capsys):
    from pemj.cli import main
    from pemj.experiment.loop import TIMED_PARTS

    assert main(["bench", "loop", "--config", TINY, "--set", f"sim.world={world}", "--iterations", "5",
                 "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    assert f"world: {world}" in out and "per iteration (median):" in out
    assert all(f"  {part}" in out for part in TIMED_PARTS)
    counts = re.search(r"([\d.]+) samples along the move, ([\d.]+) frames rendered, (\d+) training samples", out)
    assert counts and float(counts[1]) >= 2 and 1 <= float(counts[2]) <= float(counts[1])
    projection = re.search(r"competence: \d+ goals, \d+ ms a measurement; a 40-iteration run .* of its time(.*)", out)
    assert projection and "at these 5 iterations' cost and pace" in projection[1]  # a short bench says so


@pytest.mark.gl
def test_bench_loop_says_what_it_prepares_when_nothing_is_cached(pemj_cache, capsys):
    """A benchmark that must scan and train first shows that work, as a run does, instead of minutes of silence."""
    from pemj.cli import main

    assert main(["bench", "loop", "--config", TINY, "--iterations", "2", "--repeats", "1"]) == 0
    captured = capsys.readouterr()
    err = captured.err.splitlines()
    assert any(line.startswith("pemj: scanning the dataset: ") for line in err), captured.err
    assert any(line.startswith("pemj: CAE: ") and "training one now" in line for line in err), captured.err
    assert any(line.startswith("pemj: pretraining the CAE: ") for line in err), captured.err
    assert "per iteration (median):" in captured.out


@pytest.mark.gl
@pytest.mark.parametrize("world", ["gantry", "lookup"])
def test_bench_costs_tables_cost_against_memory_size_and_amplitude(tiny_cache, world, capsys):
    from pemj.bench.costs import AMPLITUDES_MM, MEMORY_SIZES
    from pemj.cli import main

    assert main(["bench", "costs", "--config", TINY, "--set", f"sim.world={world}", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    assert f"world: {world}" in out
    row_pattern = r"\| \d+ \| \d+ \| [\d.]+ \| [\d.]+ \|$"
    memory = [line.split("|")[1:-1] for line in out.splitlines() if re.match(row_pattern, line)]
    assert [int(row[0]) for row in memory] == list(MEMORY_SIZES)
    assert all(int(row[1]) == int(row[0]) + 16 and float(row[2]) > 0 for row in memory)
    moves = [line.split("|")[1:-1] for line in out.splitlines() if line.count("|") == 7 and line[2].isdigit()]
    assert [int(row[0]) for row in moves] == list(AMPLITUDES_MM)
    samples = [float(row[1]) for row in moves]
    assert samples == sorted(samples) and samples[-1] > samples[0], "longer moves record more samples"


# --- coherence --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("argv", [
    ["run", "--config", TINY, "--set", "dataset.authors_folder=jpegs", "--out", "out"],
    ["grid", "--configs", TINY, "--seeds", "1", "--set", "dataset.authors_folder=jpegs", "--out", "grid"],
    ["bench", "loop", "--config", TINY, "--set", "dataset.authors_folder=jpegs", "--iterations", "2"],
])
def test_photographs_in_the_gantry_world_are_refused_in_one_line(argv, tmp_path, monkeypatch, capsys):
    from pemj.cli import main

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PEMJ_CACHE", str(tmp_path / "cache"))
    (tmp_path / "jpegs").mkdir()
    before = sorted(tmp_path.rglob("*"))
    status = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1, err
    assert err[0].startswith("pemj: error: dataset.authors_folder (jpegs) holds photographs")
    assert "--set sim.world=lookup" in err[0]
    assert sorted(tmp_path.rglob("*")) == before, "nothing written"


def test_old_run_folders_read_as_the_gantry_world():
    old = RunLog(ROOT / "results" / "exp4-seed0").read_config()
    assert "world" not in old["sim"], "this folder predates sim.world"
    assert config_from_dict(old).sim.world == "gantry"


def _photos(folder: Path, sizes: dict[str, tuple[int, int]]) -> Path:
    """JPEGs named x{XXX}_y{YYY}.jpeg of the given (width, height), in colour, in ``folder``."""
    import imageio.v3 as iio

    folder.mkdir()
    rng = np.random.default_rng(0)
    for name, (width, height) in sizes.items():
        iio.imwrite(folder / name, rng.integers(0, 256, (height, width, 3), dtype=np.uint8), extension=".jpeg")
    return folder


@pytest.mark.parametrize("files, extra, message", [
    ({"x000_y000.jpeg": (128, 96), "x000_y050.jpeg": (128, 96), "x050_y000.jpeg": (32, 20)}, None,
     "mixes image sizes: x000_y000.jpeg is 128x96, x050_y000.jpeg is 32x20"),
    ({"x000_y000.jpeg": (64, 64)}, "x000_y050.png", "x000_y050.png is named like a frame of the authors' layout but "
                                                     "is not a JPEG"),
])
def test_a_photo_folder_that_should_not_run_is_refused_in_one_line(tmp_path, files, extra, message):
    folder = _photos(tmp_path / "photos", files)
    if extra:
        (folder / extra).write_bytes(b"\x89PNG")
    done = _pemj("run", "--config", TINY, "--set", "sim.world=lookup", "--set", f"dataset.authors_folder={folder}",
                 "--out", str(tmp_path / "run"), "--no-plots", cwd=tmp_path)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and message in lines[0], done.stderr
    assert not (tmp_path / "run").exists()


def test_non_square_photos_are_squashed_with_a_one_line_warning(tmp_path):
    folder = _photos(tmp_path / "photos", {f"x{x:03d}_y{y:03d}.jpeg": (128, 96) for x in (0, 50) for y in (0, 50)})
    done = _pemj("diagnose", "--config", TINY, "--jpeg-folder", str(folder), "--out", str(tmp_path / "d"), cwd=tmp_path)
    warnings = [line for line in done.stderr.splitlines() if line.startswith("pemj: warning:")]
    assert len(warnings) == 1 and "are 128x96, not square" in warnings[0] and "squashed to 64x64" in warnings[0]
