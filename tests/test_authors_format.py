"""pemj's writer of the authors' dataset format (their compressed_dataset.pkl), with no TensorFlow and none of their
code: the frames and positions round-trip exactly, and the file loads as their program loads it."""

import gzip
import pickle
import pickletools
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from pemj.common.config import DatasetConfig
from pemj.common.errors import PemjError

ROOT = Path(__file__).resolve().parents[1]


def test_the_authors_pickle_round_trips_frames_and_positions_exactly(fake_dataset, tmp_path):
    from pemj.world.dataset import read_authors_pickle, write_authors_pickle

    path = write_authors_pickle(fake_dataset, tmp_path / "compressed_dataset.pkl")
    back = read_authors_pickle(path, DatasetConfig(grid_step_mm=5.0, test_size=len(fake_dataset.test_indices)))
    assert np.array_equal(back.frames, fake_dataset.frames) and back.frames.dtype == np.uint8
    assert np.array_equal(back.positions_mm, fake_dataset.grid_mm)
    assert np.array_equal(back.grid_mm, fake_dataset.grid_mm)
    assert write_authors_pickle(fake_dataset, tmp_path / "again.pkl").read_bytes() == path.read_bytes(), \
        "the same frames give the same bytes"


def test_the_file_loads_as_the_authors_program_loads_it(fake_dataset, tmp_path):
    """Their Cam_sim and parse_data unpickle the list with their scripts/ on the path, so ``utils.Position`` is
    their class: a stand-in with the same constructor stands for it here (theirs imports TensorFlow)."""
    from pemj.world.dataset import write_authors_pickle

    path = write_authors_pickle(fake_dataset, tmp_path / "compressed_dataset.pkl")
    with gzip.open(path, "rb") as handle:
        globals_named = {arg for op, arg, _ in pickletools.genops(handle.read()) if op.name in ("GLOBAL",
                                                                                               "STACK_GLOBAL")}
    utils = types.ModuleType("utils")

    class Position:  # their scripts/utils.py: x, y, z = -90, speed = 1400
        def __init__(self):
            self.x, self.y, self.z, self.speed = 0, 0, -90, 1400

    Position.__module__ = "utils"
    utils.Position = Position
    sys.modules["utils"] = utils
    try:
        with gzip.open(path, "rb") as handle:
            memories = pickle.load(handle)
    finally:
        del sys.modules["utils"]
    assert len(memories) == len(fake_dataset.frames)
    first = memories[0]
    assert isinstance(first["position"], Position) and isinstance(first["command"], Position)
    assert (first["position"].z, first["position"].speed) == (-90, 1400)
    assert first["image"].shape == (64, 64) and first["image"].dtype == np.uint8
    table = {(int(float(m["position"].x) / 5), int(float(m["position"].y) / 5)) for m in memories}
    assert len(table) == len(memories), "their look-up table indexes each frame by int(x / 5), int(y / 5)"
    assert not any("pemj" in str(name) for name in globals_named), "the file names none of pemj's classes"


def test_a_file_that_is_not_in_the_authors_format_is_refused(tmp_path):
    from pemj.world.dataset import read_authors_pickle

    (tmp_path / "bad.pkl").write_bytes(gzip.compress(pickle.dumps({"not": "a list"})))
    with pytest.raises(PemjError, match="not a dataset in the authors' format"):
        read_authors_pickle(tmp_path / "bad.pkl", DatasetConfig())

    class Exploit:
        def __reduce__(self):
            return (print, ("ran code",))

    (tmp_path / "exploit.pkl").write_bytes(gzip.compress(pickle.dumps([Exploit()])))
    with pytest.raises(PemjError, match="is not part of the authors' dataset format"):
        read_authors_pickle(tmp_path / "exploit.pkl", DatasetConfig())


@pytest.mark.gl
def test_pemj_dataset_writes_the_authors_pickle(tiny_cache, tmp_path):
    import subprocess

    done = subprocess.run([sys.executable, "-m", "pemj", "dataset", "--config", str(ROOT / "configs" / "tiny.yaml"),
                           "--authors-pickle", str(tmp_path / "romi_data" / "compressed_dataset.pkl")],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "256 frames in the authors' format" in done.stdout
    assert (tmp_path / "romi_data" / "compressed_dataset.pkl").stat().st_size > 10_000


def test_the_authors_test_draw_is_their_legacy_numpy_draw():
    """``dataset.test_draw: authors``: their load_data (``np.random.seed(10)``, ``np.random.choice(range(n), 200)``),
    duplicates and all, whatever ``test_with_replacement`` says; pemj's own draw is unchanged by the key."""
    from pemj.world.dataset import draw_test_indices

    n = 24_964
    state = np.random.get_state()
    try:
        np.random.seed(10)
        theirs = np.random.choice(range(n), 200)
    finally:
        np.random.set_state(state)
    for replacement in (False, True):
        drawn = draw_test_indices(n, DatasetConfig(test_draw="authors", test_with_replacement=replacement))
        assert drawn.dtype == np.int64 and np.array_equal(drawn, theirs)
    assert np.array_equal(draw_test_indices(n, DatasetConfig()), draw_test_indices(n, DatasetConfig(test_draw="pemj")))
    assert not np.array_equal(draw_test_indices(n, DatasetConfig()), theirs)


@pytest.mark.gl
def test_another_test_set_of_a_cached_scan_is_drawn_without_scanning_again(tiny_cache, monkeypatch):
    """The frames of a scan do not depend on its test set: a config that differs only there takes the cached scan's
    frames and draws its own test set, cached under its own name, and never renders."""
    from pemj.common.config import build_config
    from pemj.world import dataset as ds
    from pemj.world.sources import dataset_of, resolve_world

    tiny = str(ROOT / "configs" / "tiny.yaml")
    scanned = dataset_of(build_config([tiny]))
    authors = build_config([tiny], ["dataset.test_draw=authors"])
    assert not resolve_world(authors).dataset_path.exists()

    def no_scan(*args, **kwargs):
        raise AssertionError("scanned again")

    monkeypatch.setattr(ds, "scan", no_scan)
    redrawn = dataset_of(authors)
    assert np.array_equal(redrawn.frames, scanned.frames) and np.array_equal(redrawn.grid_mm, scanned.grid_mm)
    assert np.array_equal(redrawn.test_indices, ds.draw_test_indices(len(scanned.frames), authors.dataset))
    assert redrawn.manifest["test"]["draw"] == "authors" and "test_set_redrawn_from" in redrawn.manifest
    assert resolve_world(authors).dataset_path.is_file()
    assert np.array_equal(dataset_of(authors).test_indices, redrawn.test_indices), "read back from its file"
