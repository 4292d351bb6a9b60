"""The device switch (``cae.device``, ``--device``), checked on the CPU: what ``auto`` picks, the refusal of
``cuda`` where torch sees no GPU, what run.json and the CAE file record, and that the CPU path computes
what it computed before the switch existed, bit for bit."""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from pemj.learning.cae import (DEVICES, FrozenEncoder, _training_signature, cae_cache_path, describe_device, ensure_cae,
                      frames_to_tensor, load_cae, resolve_device, train_cae)
from pemj.common.config import CAEConfig, Config, build_config
from pemj.common.errors import PemjError
from pemj.learning.training import torch_threads

import test_experiment_parts as parts

fake_parts = parts.fake_parts
"""The fake-camera dataset, CAE and references of test_experiment_parts (a fixture: no GL)."""

ROOT = Path(__file__).resolve().parents[1]
TINY = str(ROOT / "configs" / "tiny.yaml")
FRAMES = np.random.default_rng(0).integers(0, 256, (40, 64, 64), dtype=np.uint8)


@pytest.fixture
def no_gpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


def test_auto_takes_the_gpu_when_torch_sees_one_and_the_cpu_otherwise(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == torch.device("cuda") and resolve_device("cuda") == torch.device("cuda")
    assert resolve_device("cpu") == torch.device("cpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu") and resolve_device("cpu") == torch.device("cpu")
    assert DEVICES == ("auto", "cpu", "cuda") and Config().cae.device == "auto"


def test_cuda_without_a_gpu_is_a_one_line_error(no_gpu):
    with pytest.raises(PemjError) as error:
        resolve_device("cuda")
    message = str(error.value)
    assert "cae.device is cuda" in message and "cae.device=auto or cpu" in message and "\n" not in message
    with pytest.raises(PemjError, match="cae.device must be one of auto, cpu, cuda"):
        resolve_device("gpu")


def test_an_encoder_on_the_cpu_gives_the_codes_of_before_the_switch():
    model = train_cae(CAEConfig(epochs=1, device="cpu"), FRAMES[:32], FRAMES[32:], seed=0)[0]
    from pemj.learning.cae import _portable_convolutions

    with torch.inference_mode(), torch_threads(1), _portable_convolutions():  # the encoder's own arithmetic
        before = model.encoder(frames_to_tensor(FRAMES)).numpy()
    for device in ("cpu", torch.device("cpu")):
        encoder = FrozenEncoder(model, "float32", {"x": 1}, device)
        np.testing.assert_array_equal(encoder.encode(FRAMES), before)
        assert encoder.metadata == {"x": 1, "encode_device": "cpu"}
        assert encoder.encoder is model.encoder, "on the CPU the encoder is the model's own, not a copy"


def test_training_on_cpu_and_on_auto_without_a_gpu_gives_the_same_weights(no_gpu):
    a = train_cae(CAEConfig(epochs=1, device="cpu"), FRAMES[:32], FRAMES[32:], seed=3)[0]
    b = train_cae(CAEConfig(epochs=1, device="auto"), FRAMES[:32], FRAMES[32:], seed=3)[0]
    for key, tensor in a.state_dict().items():
        assert torch.equal(tensor, b.state_dict()[key]), key
    assert all(p.device.type == "cpu" for p in b.parameters())


def test_the_device_enters_neither_the_cache_name_nor_a_cpu_checkpoint_signature(fake_dataset, tmp_path,
                                                                                monkeypatch, no_gpu):
    monkeypatch.setenv("PEMJ_CACHE", str(tmp_path))
    names = {cae_cache_path(build_config([], [f"cae.device={device}"]), fake_dataset).name for device in DEVICES}
    assert len(names) == 1
    cpu = _training_signature(CAEConfig(), 10, 2, 0, torch.device("cpu"))
    assert "device" not in cpu, "CPU checkpoints written before the switch must still resume"
    assert _training_signature(CAEConfig(), 10, 2, 0, torch.device("cuda"))["device"] == "cuda"


def test_ensure_cae_records_the_devices_in_the_file_and_the_encoder(fake_dataset, tmp_path, monkeypatch, no_gpu):
    monkeypatch.setenv("PEMJ_CACHE", str(tmp_path))
    config = build_config([], ["cae.epochs=1", "cae.device=auto"])
    trained = ensure_cae(config, fake_dataset)
    assert trained.metadata["cae_source"] == "trained"
    assert trained.metadata["train_device"] == "cpu" and trained.metadata["encode_device"] == "cpu"
    assert load_cae(trained.metadata["cae_file"])[1]["train_device"] == "cpu"
    cached = ensure_cae(dataclasses.replace(config, cae=dataclasses.replace(config.cae, device="cpu")), fake_dataset)
    assert cached.metadata["cae_source"] == "cached", "the device is not part of the cache name"
    np.testing.assert_array_equal(cached.encode(FRAMES), trained.encode(FRAMES))


def test_a_run_folder_from_before_the_switch_reads_as_cpu_and_without_tensorboard():
    from pemj.common.config import config_from_dict, config_to_dict

    data = config_to_dict(Config())
    del data["cae"]["device"], data["run"]["tensorboard"]
    old = config_from_dict(data)
    assert old.cae.device == "cpu" and old.run.tensorboard is False
    assert config_from_dict(config_to_dict(Config())).cae.device == "auto"


def test_describe_device_names_the_cpu():
    assert describe_device(torch.device("cpu")) == "cpu"


def test_run_json_records_the_setting_and_the_devices(fake_parts, tmp_path):
    from pemj.experiment.loop import start_run

    config, inputs = fake_parts
    info = start_run(config, tmp_path / "run", inputs=inputs, gantry=parts._gantry(config))
    assert info["cae"]["device"] == "auto"
    assert info["cae"]["train_device"] == "cpu" and info["cae"]["encode_device"] == "cpu"


@pytest.mark.gl
@pytest.mark.slow
def test_cli_train_cae_on_the_cpu_records_its_device(tmp_path, tiny_cache):
    result = subprocess.run([sys.executable, "-m", "pemj", "train-cae", "--config", TINY, "--epochs", "1",
                             "--device", "cpu", "--weights", str(tmp_path / "cae.pt"), "--out", str(tmp_path / "o")],
                            capture_output=True, text=True, timeout=600, env=os.environ.copy(), cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "training on cpu" in result.stdout
    assert json.loads((tmp_path / "o" / "history.json").read_text())["device"] == "cpu"
    assert load_cae(tmp_path / "cae.pt")[1]["train_device"] == "cpu"
