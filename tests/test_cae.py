"""CAE: shapes and ranges of both architectures, training lowers the loss, resume, weights files, cache."""

import dataclasses

import numpy as np
import pytest
import torch

from pemj.learning.cae import (FrozenEncoder, build_cae, cae_cache_path, ensure_cae, frames_to_tensor, load_cae,
                               save_cae, train_cae)
from pemj.common.config import CAEConfig, Config
from pemj.common.errors import PemjError


def synthetic_frames(n, seed=0):
    """Bright discs on a gradient: a fixed, structured set that an autoencoder can learn quickly."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:64, 0:64]
    frames = np.empty((n, 64, 64), np.uint8)
    for i in range(n):
        cx, cy, r = rng.uniform(10, 54), rng.uniform(10, 54), rng.uniform(5, 12)
        image = 40 + 60 * xx / 63 + 120 * ((xx - cx) ** 2 + (yy - cy) ** 2 < r ** 2)
        frames[i] = np.clip(image, 0, 255)
    return frames


FRAMES = synthetic_frames(96)
SMALL = CAEConfig(epochs=2)


@pytest.fixture(scope="module")
def trained():
    return train_cae(dataclasses.replace(SMALL, epochs=12), FRAMES[:80], FRAMES[80:], seed=0)


@pytest.mark.parametrize("architecture", ["light", "paper"])
def test_shapes_dtypes_ranges(architecture):
    model = build_cae(architecture).eval()
    x = frames_to_tensor(FRAMES[:2])
    with torch.no_grad():
        codes = model.encoder(x)
        decoded = model.decoder(codes)
    assert codes.shape == (2, 32) and codes.dtype == torch.float32
    assert torch.all((codes > 0) & (codes < 1))
    assert decoded.shape == (2, 1, 64, 64) and torch.all((decoded > 0) & (decoded < 1))


def test_paper_architecture_has_the_authors_layers():
    model = build_cae("paper")
    convs = [m for m in model.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == [256, 128, 128, 32, 128, 512, 1]
    dense = [m for m in model.modules() if isinstance(m, torch.nn.Linear)]
    assert [(d.in_features, d.out_features) for d in dense] == [(8192, 32), (32, 64)]


def test_frames_are_scaled_to_unit_interval():
    x = frames_to_tensor(np.array([[[0, 255] * 32] * 64], np.uint8))
    assert x.shape == (1, 1, 64, 64) and x.min() == 0 and x.max() == 1


def test_reconstruction_loss_falls(trained):
    _, history = trained
    untrained = train_cae(dataclasses.replace(SMALL, epochs=0), FRAMES[:80], FRAMES[80:], seed=0)[0]
    with torch.no_grad():
        x = frames_to_tensor(FRAMES[80:])
        before = torch.nn.functional.mse_loss(untrained(x), x).item()
    assert history["epoch"] == list(range(1, 13))
    assert history["val_loss"][-1] < 0.5 * before
    assert history["train_loss"][-1] < 0.5 * history["train_loss"][0]


def test_encoder_codes_shape_dtype_range_and_batching(trained):
    encoder = FrozenEncoder(trained[0])
    codes = encoder.encode(FRAMES)
    assert codes.shape == (96, 32) and codes.dtype == np.float32
    assert np.all((codes > 0) & (codes < 1))
    np.testing.assert_allclose(encoder.encode(FRAMES[5]), codes[5:6], atol=1e-6)  # batch size changes kernels
    assert encoder.encode(FRAMES[:0]).shape == (0, 32)


def test_precisions_keep_codes_close(trained):
    reference = FrozenEncoder(trained[0], "float32").encode(FRAMES)
    channels_last = FrozenEncoder(build_and_copy(trained[0]), "channels_last").encode(FRAMES)
    bf16 = FrozenEncoder(build_and_copy(trained[0]), "bfloat16").encode(FRAMES)
    assert np.abs(channels_last - reference).max() < 1e-5
    assert np.abs(bf16 - reference).max() < 5e-2
    with pytest.raises(PemjError, match="cae.precision"):
        FrozenEncoder(trained[0], "float16")


def build_and_copy(model):
    other = build_cae(model.architecture, model.code_size)
    other.load_state_dict(model.state_dict())
    return other


def test_save_load_gives_the_same_codes(trained, tmp_path):
    model, _ = trained
    path = save_cae(model, tmp_path / "cae.pt", {"scene_hash": "abc"})
    loaded, metadata = load_cae(path, {"architecture": "light", "code_size": 32, "scene_hash": "abc"})
    assert metadata["scene_hash"] == "abc"
    np.testing.assert_array_equal(FrozenEncoder(loaded).encode(FRAMES), FrozenEncoder(model).encode(FRAMES))
    assert not list(tmp_path.glob("*.tmp"))


def test_killed_training_resumes_where_it_stopped(tmp_path):
    checkpoint = tmp_path / "run.ckpt"
    straight, h_straight = train_cae(dataclasses.replace(SMALL, epochs=3), FRAMES[:64], FRAMES[64:], seed=1)
    train_cae(dataclasses.replace(SMALL, epochs=2), FRAMES[:64], FRAMES[64:], seed=1, checkpoint_path=checkpoint)
    calls = []
    resumed, h_resumed = train_cae(dataclasses.replace(SMALL, epochs=3), FRAMES[:64], FRAMES[64:], seed=1,
                                   checkpoint_path=checkpoint, progress=lambda done, total: calls.append(done))
    assert calls[0] == 2 * 2 and calls[-1] == 3 * 2  # 64 frames / 32 = 2 steps per epoch; only epoch 3 ran
    assert h_resumed["epoch"] == [1, 2, 3]
    for a, b in zip(straight.state_dict().values(), resumed.state_dict().values()):
        assert torch.equal(a, b)
    assert h_resumed["train_loss"] == h_straight["train_loss"]


def test_checkpoint_of_other_settings_is_refused(tmp_path):
    checkpoint = tmp_path / "run.ckpt"
    train_cae(dataclasses.replace(SMALL, epochs=1), FRAMES[:32], FRAMES[32:40], seed=1, checkpoint_path=checkpoint)
    with pytest.raises(PemjError, match="other settings"):
        train_cae(dataclasses.replace(SMALL, epochs=2, batch_size=16), FRAMES[:32], FRAMES[32:40], seed=1,
                  checkpoint_path=checkpoint)
    with pytest.raises(PemjError, match="other settings"):
        train_cae(dataclasses.replace(SMALL, epochs=2, train_threads=SMALL.train_threads + 1), FRAMES[:32],
                  FRAMES[32:40], seed=1, checkpoint_path=checkpoint)


def _one_line(error):
    message = str(error.value)
    assert "\n" not in message
    return message


def test_bad_weight_files_give_one_line_errors(trained, tmp_path):
    model, _ = trained
    with pytest.raises(PemjError) as error:
        load_cae(tmp_path / "missing.pt")
    assert "does not exist" in _one_line(error)
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"\x00not a torch file" * 10)
    with pytest.raises(PemjError) as error:
        load_cae(corrupt)
    assert "corrupt" in _one_line(error)
    good = save_cae(model, tmp_path / "good.pt", {"scene_hash": "abc"})
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(PemjError) as error:
        load_cae(truncated)
    assert "corrupt or truncated" in _one_line(error)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(PemjError) as error:
        load_cae(foreign)
    assert "not a pemj CAE" in _one_line(error)
    for expected, word in (({"architecture": "paper"}, "architecture"), ({"code_size": 16}, "code_size"),
                           ({"scene_hash": "other"}, "scene_hash")):
        with pytest.raises(PemjError) as error:
            load_cae(good, expected)
        assert word in _one_line(error)


def _tiny_dataset(scene="scene-a"):
    from pemj.world.dataset import Dataset

    frames = synthetic_frames(48, seed=3)
    positions = np.random.default_rng(0).random((48, 2)) * 750
    return Dataset(frames=frames, positions_mm=positions, grid_mm=positions.copy(),
                   test_indices=np.arange(0, 48, 6, dtype=np.int64), manifest={"scene_hash": scene})


def test_ensure_cae_trains_once_then_uses_the_cache(pemj_cache):
    config = dataclasses.replace(Config(), cae=CAEConfig(epochs=1))
    dataset = _tiny_dataset()
    first = ensure_cae(config, dataset)
    path = cae_cache_path(config, dataset)
    assert path.is_file() and path.parent == pemj_cache / "cae"
    assert not list(path.parent.glob("*.ckpt"))
    stamp = path.stat().st_mtime_ns
    second = ensure_cae(config, dataset)
    assert path.stat().st_mtime_ns == stamp
    np.testing.assert_array_equal(first.encode(dataset.frames), second.encode(dataset.frames))
    assert first.metadata["n_train"] == 40  # 48 frames minus the 8 test frames


def test_ensure_cae_with_weights_checks_the_scene(pemj_cache, trained, tmp_path):
    path = save_cae(trained[0], tmp_path / "w.pt", {"scene_hash": "scene-a"})
    config = dataclasses.replace(Config(), cae=CAEConfig(weights=str(path)))
    encoder = ensure_cae(config, _tiny_dataset("scene-a"))
    assert encoder.encode(FRAMES[:3]).shape == (3, 32)
    with pytest.raises(PemjError, match="scene_hash"):
        ensure_cae(config, _tiny_dataset("scene-b"))


def test_same_seed_same_cae_other_seed_differs():
    a = build_cae("light", seed=0).state_dict()
    b = build_cae("light", seed=0).state_dict()
    c = build_cae("light", seed=1).state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)


@pytest.mark.gl
def test_cli_train_cae_finds_or_trains_and_writes_figures(tiny_cache, tmp_path):
    """`pemj train-cae` keeps a cached CAE, retrains with --force into --weights, and writes its figures."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    tiny = str(Path(__file__).resolve().parents[1] / "configs" / "tiny.yaml")
    command = [sys.executable, "-m", "pemj", "train-cae", "--config", tiny]
    kept = subprocess.run([*command, "--out", str(tmp_path / "kept")], capture_output=True, text=True, timeout=300)
    assert kept.returncode == 0, kept.stderr
    assert "exists; kept it" in kept.stdout
    weights = tmp_path / "w" / "cae.pt"
    trained = subprocess.run([*command, "--epochs", "1", "--weights", str(weights), "--out", str(tmp_path / "new")],
                             capture_output=True, text=True, timeout=300)
    assert trained.returncode == 0, trained.stderr
    assert weights.is_file()
    history = json.loads((tmp_path / "new" / "history.json").read_text())
    assert history["epochs"] == 1 and len(history["history"]["val_loss"]) == 1
    for name in ("loss_curve.png", "reconstructions.png"):
        assert (tmp_path / "new" / name).stat().st_size > 5_000
    again = subprocess.run([*command, "--epochs", "1", "--weights", str(weights), "--out", str(tmp_path / "again")],
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "exists; kept it" in again.stdout, again.stderr
    other = subprocess.run([*command, "--epochs", "3", "--weights", str(weights), "--out", str(tmp_path / "other")],
                           capture_output=True, text=True, timeout=300)  # not the CAE it asks for: not kept
    assert other.returncode == 2 and "Traceback" not in other.stderr
    assert other.stderr.strip() == (f"pemj: error: {weights} exists and was trained with other settings (epochs 1, "
                                    "not 3); add --force to retrain it, or pass another --weights")
    assert not (tmp_path / "other").exists()
    bad = subprocess.run([*command, "--out", str(weights)], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "is a file" in bad.stderr and "Traceback" not in bad.stderr


def test_shipped_weights_are_used_when_the_dataset_matches_and_not_otherwise(fake_dataset, small_config, tmp_path,
                                                                             monkeypatch):
    """With an empty cache, a shipped CAE named for this dataset is used as it is (nothing trained); one
    made for other data is not, and a CAE is trained instead."""
    import pemj.learning.cae as cae

    monkeypatch.setenv("PEMJ_CACHE", str(tmp_path / "cache"))
    config = dataclasses.replace(small_config, cae=dataclasses.replace(small_config.cae, epochs=1))
    shipped = tmp_path / "shipped"
    shipped.mkdir()
    monkeypatch.setattr(cae, "SHIPPED_DIR", shipped)
    model = build_cae("light", seed=3)
    name = cae_cache_path(config, fake_dataset).name
    save_cae(model, shipped / name, {"scene_hash": fake_dataset.manifest.get("scene_hash"),
                                     "dataset_fingerprint": cae.dataset_fingerprint(fake_dataset)})
    encoder = ensure_cae(config, fake_dataset)
    assert encoder.metadata["cae_source"] == "shipped" and encoder.metadata["cae_file"] == str(shipped / name)
    assert not (tmp_path / "cache" / "cae").exists() or not any((tmp_path / "cache" / "cae").iterdir())
    frames = fake_dataset.frames[:4]
    assert np.array_equal(encoder.encode(frames), FrozenEncoder(model).encode(frames))

    other = dataclasses.replace(config, dataset=dataclasses.replace(config.dataset, test_seed=11))
    from pemj.world.dataset import draw_test_indices

    moved = dataclasses.replace(fake_dataset, test_indices=draw_test_indices(len(fake_dataset), other.dataset))
    trained = ensure_cae(other, moved)
    assert trained.metadata["cae_source"] == "trained"
    assert ensure_cae(other, moved).metadata["cae_source"] == "cached"
