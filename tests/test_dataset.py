"""Dataset: scan layout, fixed test set, file round trip and its errors, the authors' JPEG layout,
the cache, the contact sheet."""

from __future__ import annotations

import dataclasses
import json

import imageio.v3 as iio
import numpy as np
import pytest

from pemj.world import dataset as ds
from pemj.common.config import Config, DatasetConfig, SimConfig
from pemj.common.errors import PemjError
from pemj.world.sources import dataset_of, resolve_world


def test_scan_layout_and_settled_positions(fake_dataset, small_dataset_config):
    n = 13
    assert len(fake_dataset) == n * n
    assert fake_dataset.frames.shape == (n * n, 64, 64) and fake_dataset.frames.dtype == np.uint8
    ix, iy = 4, 9
    assert np.array_equal(fake_dataset.grid_mm[ix * n + iy], [20.0, 45.0])
    tol = SimConfig().settle_position_mm
    assert np.all(np.abs(fake_dataset.positions_mm - fake_dataset.grid_mm) < tol)
    assert not np.array_equal(fake_dataset.positions_mm, fake_dataset.grid_mm), "measured, not commanded"
    assert fake_dataset.manifest["settle"]["unsettled_points"] == 0
    assert fake_dataset.manifest["mujoco_warnings"] == {}
    assert np.allclose(fake_dataset.positions(750.0), fake_dataset.positions_mm / 750.0)


@pytest.mark.gl
def test_real_scan_frames_distinct_and_manifest(small_dataset):
    frames = small_dataset.frames.reshape(len(small_dataset), -1)
    assert len(np.unique(frames, axis=0)) == len(small_dataset), "distinct positions, distinct frames"
    manifest = small_dataset.manifest
    assert manifest["camera"] == {"name": "down", "size": 64, "fovy_deg": 53.0, "height_mm": 600.0}
    assert manifest["gl_backend"] in ("egl", "osmesa", "glfw")
    assert manifest["scene_hash"] == resolve_world(Config()).scene_hash
    assert set(manifest["versions"]) == {"mujoco", "numpy", "pemj"}
    assert manifest["grid"]["points_per_axis"] == 13


def test_test_set_is_seeded_distinct_and_in_range(fake_dataset, small_dataset_config):
    test = fake_dataset.test_indices
    assert test.shape == (20,) and test.dtype == np.int64
    assert len(np.unique(test)) == 20 and test.min() >= 0 and test.max() < len(fake_dataset)
    assert np.array_equal(test, ds.draw_test_indices(len(fake_dataset), small_dataset_config))
    other = ds.draw_test_indices(len(fake_dataset), dataclasses.replace(small_dataset_config, test_seed=11))
    assert not np.array_equal(test, other)
    train = fake_dataset.train_indices()
    assert len(train) == len(fake_dataset) - 20 and not np.intersect1d(train, test).size
    big = dataclasses.replace(small_dataset_config, test_size=500)
    with pytest.raises(PemjError, match="test_size"):
        ds.draw_test_indices(169, big)
    assert len(ds.draw_test_indices(169, dataclasses.replace(big, test_with_replacement=True))) == 500


def test_file_round_trip_is_exact_and_atomic(fake_dataset, tmp_path):
    path = ds.save_dataset(fake_dataset, tmp_path / "sub" / "d.npz")
    assert [p.name for p in path.parent.iterdir()] == ["d.npz"], "no temporary file left behind"
    loaded = ds.load_dataset(path, expected_scene_hash=fake_dataset.manifest["scene_hash"])
    for name in ds.ARRAYS:
        assert np.array_equal(getattr(loaded, name), getattr(fake_dataset, name))
        assert getattr(loaded, name).dtype == getattr(fake_dataset, name).dtype
    assert loaded.manifest == json.loads(json.dumps(fake_dataset.manifest))


def test_missing_truncated_corrupt_and_foreign_files(fake_dataset, tmp_path):
    good = ds.save_dataset(fake_dataset, tmp_path / "good.npz")
    with pytest.raises(PemjError, match=r"none\.npz does not exist"):
        ds.load_dataset(tmp_path / "none.npz")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(PemjError, match=r"truncated\.npz is truncated"):
        ds.load_dataset(truncated)
    corrupt = tmp_path / "corrupt.npz"
    data = bytearray(good.read_bytes())
    data[2000:2400] = bytes(400)
    corrupt.write_bytes(bytes(data))
    with pytest.raises(PemjError, match=r"corrupt\.npz is corrupt"):
        ds.load_dataset(corrupt)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, frames=np.zeros((2, 64, 64), np.uint8))
    with pytest.raises(PemjError, match=r"foreign\.npz is not a pemj dataset"):
        ds.load_dataset(foreign)
    text = tmp_path / "text.npz"
    text.write_text("hello")
    with pytest.raises(PemjError, match=r"text\.npz is (truncated|corrupt)"):
        ds.load_dataset(text)
    with pytest.raises(PemjError, match="made from another scene"):
        ds.load_dataset(good, expected_scene_hash="0123456789abcdef")
    shaped = dataclasses.replace(fake_dataset, positions_mm=fake_dataset.positions_mm[:5])
    with pytest.raises(PemjError, match="is corrupt: positions"):
        ds.load_dataset(ds.save_dataset(shaped, tmp_path / "shaped.npz"))


def test_jpeg_folder_round_trip(fake_dataset, small_dataset_config, tmp_path):
    folder = ds.write_jpeg_folder(fake_dataset, tmp_path / "jpeg")
    names = sorted(p.name for p in folder.iterdir())
    assert len(names) == len(fake_dataset) and "x020_y045.jpeg" in names
    back = ds.read_jpeg_folder(folder, small_dataset_config)
    assert np.array_equal(back.grid_mm, fake_dataset.grid_mm), "sorted by (x, y) = grid order"
    assert np.array_equal(back.positions_mm, back.grid_mm)
    error = np.abs(back.frames.astype(int) - fake_dataset.frames)
    assert error.mean() < 2.0 and error.max() < 40
    assert back.manifest["source"] == "jpeg-folder"
    assert np.array_equal(back.test_indices, fake_dataset.test_indices)


def test_authors_jpegs_are_grayed_and_resized_like_opencv(tmp_path, small_dataset_config):
    rgb = np.zeros((128, 128, 3), np.uint8)
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 200, 100, 50
    iio.imwrite(tmp_path / "x5_y790.jpeg", rgb, plugin="pillow", extension=".jpeg", quality=100)
    (tmp_path / "notes.txt").write_text("ignored")
    one = ds.read_jpeg_folder(tmp_path, dataclasses.replace(small_dataset_config, test_size=1))
    assert one.frames.shape == (1, 64, 64) and np.array_equal(one.grid_mm, [[5.0, 790.0]])
    assert abs(int(np.median(one.frames)) - round(0.299 * 200 + 0.587 * 100 + 0.114 * 50)) <= 2
    image = np.arange(128 * 128, dtype=float).reshape(128, 128)
    halves = image.reshape(64, 2, 64, 2).mean(axis=(1, 3))
    assert np.allclose(ds.resize_bilinear(image), halves), "2x down = 2x2 means (half-pixel centres)"


def test_jpeg_folder_errors(tmp_path, small_dataset_config):
    with pytest.raises(PemjError, match="does not exist"):
        ds.read_jpeg_folder(tmp_path / "nope", small_dataset_config)
    with pytest.raises(PemjError, match="holds no"):
        ds.read_jpeg_folder(tmp_path, small_dataset_config)
    (tmp_path / "x000_y000.jpeg").write_bytes(b"not a jpeg")
    with pytest.raises(PemjError, match="cannot be read"):
        ds.read_jpeg_folder(tmp_path, small_dataset_config)


def test_grid_must_fit_the_step_and_the_travel():
    with pytest.raises(PemjError, match="multiple"):
        ds.grid_axis(DatasetConfig(grid_max_mm=62.0))
    with pytest.raises(PemjError, match="beyond the gantry's travel"):
        ds.scan(SimConfig(), DatasetConfig(grid_max_mm=800.0), fake_camera=True)


def test_ensure_dataset_uses_path_folder_then_cache(small_config, fake_dataset, pemj_cache, tmp_path,
                                                     monkeypatch):
    calls = []

    def fake_scan(sim_config, dataset_config, progress=None, scene_hash=None):
        calls.append(1)
        if progress is not None:
            progress(1, 1)
        return fake_dataset

    monkeypatch.setattr(ds, "scan", fake_scan)
    first = dataset_of(small_config)
    sources = resolve_world(small_config)
    path = sources.dataset_path
    assert path.parent == pemj_cache and path.is_file() and len(calls) == 1
    assert sources.scene_hash in path.name and "grid5x60" in path.name
    second = dataset_of(small_config)
    assert len(calls) == 1 and np.array_equal(second.frames, first.frames), "loaded from the cache"
    explicit = dataclasses.replace(small_config, dataset=dataclasses.replace(small_config.dataset,
                                                                             path=str(tmp_path / "x.npz")))
    with pytest.raises(PemjError, match="x.npz does not exist"):
        dataset_of(explicit)
    ds.save_dataset(fake_dataset, tmp_path / "x.npz")
    assert len(dataset_of(explicit)) == len(fake_dataset)
    folder = ds.write_jpeg_folder(fake_dataset, tmp_path / "authors")
    authors = dataclasses.replace(small_config, dataset=dataclasses.replace(small_config.dataset,
                                                                            authors_folder=str(folder)))
    assert dataset_of(authors).manifest["source"] == "jpeg-folder"
    assert len(calls) == 1


def test_contact_sheet_and_frame_png(fake_dataset, tmp_path):
    sheet = iio.imread(ds.contact_sheet(fake_dataset, tmp_path / "sheet.png", cells=4, gap=2))
    assert sheet.shape == (4 * 66 - 2, 4 * 66 - 2)
    n = 13
    top_left = fake_dataset.frames[0 * n + (n - 1)]
    assert np.array_equal(sheet[:64, :64], top_left), "top left = min x, max y"
    frame = iio.imread(ds.save_frame_png(fake_dataset.frames[0], tmp_path / "f.png", scale=8))
    assert frame.shape == (512, 512) and np.array_equal(frame[::8, ::8], fake_dataset.frames[0])


SMALL_CLI = ["--set", "dataset.grid_max_mm=60", "--set", "sim.motor_range_mm=60", "--set", "dataset.test_size=10"]
"""A 13 × 13 scan through the CLI (the motor range may not exceed the scanned area)."""


@pytest.mark.gl
def test_cli_dataset_writes_file_sheet_frame_and_jpegs(tmp_path, capsys):
    from pemj.cli import main

    out = tmp_path / "d.npz"
    args = ["dataset", *SMALL_CLI, "--out", str(out), "--frame", str(tmp_path / "f.png"),
            "--jpeg-folder", str(tmp_path / "jpeg")]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert f"wrote {out} (169 frames" in printed and "d-contact.png" in printed
    assert len(ds.load_dataset(out)) == 169 and len(list((tmp_path / "jpeg").iterdir())) == 169
    assert iio.imread(tmp_path / "f.png").shape == (512, 512)
    assert main(["dataset", *SMALL_CLI, "--out", str(out)]) == 0
    assert "kept it" in capsys.readouterr().out
    out.write_bytes(b"garbage")
    assert main(["dataset", *SMALL_CLI, "--out", str(out)]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("pemj: error: dataset file") and "--force" in error and "\n" not in error


@pytest.mark.gl
def test_cli_dataset_writes_the_test_set_file_beside_a_cached_scan_it_keeps(tmp_path, capsys):
    """A scan cached before test-set files existed (or whose file was removed) gets one from ``pemj dataset``."""
    from pemj.cli import main

    out = tmp_path / "dataset-0123456789abcdef-grid5x60-test10s10.npz"
    assert main(["dataset", *SMALL_CLI, "--out", str(out)]) == 0
    test_set_file = out.with_name(ds.test_set_file_name(out))
    assert test_set_file.is_file()
    test_set_file.unlink()
    assert main(["dataset", *SMALL_CLI, "--out", str(out)]) == 0
    assert "kept it" in capsys.readouterr().out
    written = ds.load_dataset(test_set_file)
    scan = ds.load_dataset(out)
    assert np.array_equal(written.frames, scan.frames[scan.test_indices])


def test_cli_bench_part_that_is_missing_is_a_clean_error(capsys, monkeypatch):
    import importlib

    from pemj.cli import main

    real = importlib.import_module

    def missing(name, *rest):
        if name == "pemj.bench.learning":
            raise ModuleNotFoundError(f"No module named '{name}'", name=name)
        return real(name, *rest)

    monkeypatch.setattr(importlib, "import_module", missing)
    assert main(["bench", "learning"]) == 2
    assert "benchmark 'learning' is not part of this pemj yet" in capsys.readouterr().err


def test_a_test_set_file_holds_the_test_rows_and_names_the_whole_scans_cae(fake_dataset, tmp_path):
    """The test rows in test order, duplicates kept, test indices 0…k−1, and the whole scan's fingerprint, so that
    :func:`pemj.learning.cae.dataset_fingerprint` (the CAE's name) is the scan's; found beside the scan."""
    from pemj.learning.cae import dataset_fingerprint

    scan = dataclasses.replace(fake_dataset, test_indices=np.array([3, 1, 3, 0], dtype=np.int64))
    scan_file = tmp_path / "dataset-0123456789abcdef-grid5x60-test4s10r.npz"
    ds.save_dataset(scan, scan_file)
    written = ds.save_test_set(scan, scan_file)
    assert written.name == "testset-0123456789abcdef-grid5x60-test4s10r.npz"
    found = ds.find_test_set(scan_file, scan.manifest.get("scene_hash"))
    assert np.array_equal(found.frames, scan.frames[[3, 1, 3, 0]])
    assert np.array_equal(found.positions_mm, scan.positions_mm[[3, 1, 3, 0]])
    assert found.test_indices.tolist() == [0, 1, 2, 3]
    assert dataset_fingerprint(found) == dataset_fingerprint(scan) != dataset_fingerprint(
        dataclasses.replace(found, manifest={}))
    assert ds.find_test_set(tmp_path / "dataset-fedcba9876543210-grid5x60-test4s10r.npz", None) is None


def test_a_test_set_file_is_refused_as_a_dataset_to_run_on(fake_dataset, tmp_path):
    """It holds 200 frames and names the whole scan's CAE and reference levels: run on, it would train and cache
    under the scan's names. pemj verify reads it; dataset.path does not take it."""
    scan_file = tmp_path / "dataset-0123456789abcdef-grid5x60-test4s10.npz"
    written = ds.save_test_set(fake_dataset, scan_file)
    config = Config()
    config = dataclasses.replace(config, sim=dataclasses.replace(config.sim, world="lookup"),
                                 dataset=dataclasses.replace(config.dataset, path=str(written)))
    with pytest.raises(PemjError, match="is a scan's test-set file"):
        resolve_world(config)


def test_a_stale_test_set_file_is_rewritten_and_a_fresh_one_left_alone(fake_dataset, tmp_path):
    """Beside a rescanned scan (another manifest) the old test-set file would name the old scan's CAE."""
    scan_file = tmp_path / "dataset-0123456789abcdef-grid5x60-test4s10.npz"
    ds.save_dataset(fake_dataset, scan_file)
    loaded = ds.load_dataset(scan_file)
    ds.refresh_test_set(loaded, scan_file)
    target = scan_file.with_name(ds.test_set_file_name(scan_file))
    before = target.stat().st_mtime_ns
    ds.refresh_test_set(loaded, scan_file)
    assert target.stat().st_mtime_ns == before, "the same scan's file is kept"
    rescanned = dataclasses.replace(loaded, manifest={**loaded.manifest, "created": "later"})
    ds.refresh_test_set(rescanned, scan_file)
    assert ds.check_dataset_file(target)["created"] == "later"
