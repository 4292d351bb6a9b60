"""The convolutional autoencoder: 64×64 grayscale frames ↔ 32-D sigmoid codes.

Two architectures (``cae.architecture``):

* ``paper``: the authors' layers exactly (AC §3.2). Encoder conv 256/128/128 (3×3, ReLU, same)
  each followed by 2×2 max-pooling, flatten 8192, dense 32 sigmoid. Decoder dense 64 ReLU, reshape
  8×8×1, conv 32/128/512 (3×3, ReLU) each followed by 2× nearest upsampling, conv 1 sigmoid.
  Its last decoder layer convolves 512 channels at 64×64: ~2.4 GMAC per frame for a training
  step, far too heavy to pretrain 40 epochs on ~25k frames on a 2-core CPU.
* ``light`` (pemj's default): three stride-2 3×3 convs 8/16/32 (ReLU), dense 32 sigmoid;
  decoder dense 2048 ReLU, reshape 32×8×8, three 4×4 stride-2 transposed convs 16/8/1 (ReLU,
  ReLU, sigmoid). Same input, code and output as ``paper``; docs/learning.md has the measured
  costs and reconstruction errors of both on this scene.

Frames are uint8 (n, 64, 64); the networks see float32 (n, 1, 64, 64) = frames / 255 (AC §2.2).
Codes are float32 in (0, 1)^32. Pretraining (:func:`train_cae`) is Adam 1e-3 on the MSE, batch
32 (AC §3.2), resumable from a per-epoch checkpoint; the CAE is frozen during experiments
(:class:`FrozenEncoder`). :func:`ensure_cae` finds or trains the CAE a run needs.

Both pretraining and encoding run on ``cae.device`` (:func:`resolve_device`: ``auto``, ``cpu`` or
``cuda``). The weights are drawn and stored on the CPU whatever the device, so the device changes
neither the cache file's name nor the dataset fingerprint; on the CPU the arithmetic is the same as
before the switch existed, bit for bit.
"""

from __future__ import annotations

import contextlib
import copy
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import numpy as np
import torch
from torch import nn

from pemj.common.files import atomic_writer
from pemj.common.fingerprint import frames_fingerprint
from pemj.common.config import CAEConfig, Config
from pemj.common import numerics
from pemj.common.errors import PemjError
from pemj.learning.training import torch_threads

FRAME_SIZE = 64
"""Frame side in pixels (AC §2.1)."""
PIXEL_SCALE = 255.0
"""uint8 frames are divided by this to give [0, 1] inputs (AC §2.2)."""
ARCHITECTURES = ("light", "paper")
"""Values of ``cae.architecture``."""
PRECISIONS = ("float32", "channels_last", "bfloat16")
"""Values of ``cae.precision`` (encoder arithmetic on the hot path)."""
DEVICES = ("auto", "cpu", "cuda")
"""Values of ``cae.device``: where the CAE is pretrained and encodes."""
WEIGHTS_FORMAT = "pemj-cae"
"""The ``format`` tag inside a CAE weights file."""
WEIGHTS_VERSION = 1
"""Bumped when the weights file layout changes."""
ENCODE_BATCH = 256
"""Frames per encoder call inside :meth:`FrozenEncoder.encode` (bounds peak memory)."""
ENCODE_THREADS = 1
"""Torch threads while encoding: on a loaded 2-core CPU two spinning OpenMP threads made 20 frames
cost 66 ms instead of 1 ms (docs/learning.md); idle, the second thread gains little at these sizes."""

Progress = Callable[[int, int], None]
"""``progress(done_steps, total_steps)``: called after each training step; library code never prints."""


def resolve_device(setting: str) -> torch.device:
    """``cae.device`` → the torch device it names: ``auto`` is the first CUDA GPU when torch sees one,
    else the CPU; ``cuda`` where torch sees none is a one-line :class:`PemjError`."""
    if setting not in DEVICES:
        raise PemjError(f"cae.device must be one of {', '.join(DEVICES)}, not {setting!r}")
    if setting == "cpu":
        return torch.device("cpu")
    if torch.cuda.is_available():
        return torch.device("cuda")
    if setting == "auto":
        return torch.device("cpu")
    why = (f"this torch ({torch.__version__}) is built for the CPU only" if torch.version.cuda is None
           else f"torch {torch.__version__} (CUDA {torch.version.cuda}) finds no GPU or driver")
    raise PemjError(f"cae.device is cuda, but {why}; use cae.device=auto or cpu (or --device auto)")


def describe_device(device: torch.device) -> str:
    """``cpu``, or ``cuda`` with the GPU's name (``cuda (NVIDIA H100 80GB HBM3)``): what run.json records."""
    if device.type != "cuda":
        return device.type
    return f"cuda ({torch.cuda.get_device_name(device)})"


@contextlib.contextmanager
def _deterministic_gpu(device: torch.device):
    """On a GPU, cuDNN's deterministic algorithms for the duration (the same seed gives the same CAE on
    the same GPU); nothing changes on the CPU."""
    if device.type != "cuda":
        yield
        return
    cudnn = torch.backends.cudnn
    before = (cudnn.deterministic, cudnn.benchmark)
    cudnn.deterministic, cudnn.benchmark = True, False
    try:
        yield
    finally:
        cudnn.deterministic, cudnn.benchmark = before


class CAE(nn.Module):
    """Encoder (n, 1, 64, 64) → (n, code_size) in (0, 1); decoder back to (n, 1, 64, 64) in (0, 1)."""

    def __init__(self, encoder: nn.Module, decoder: nn.Module, architecture: str, code_size: int) -> None:
        super().__init__()
        self.encoder = encoder
        self.decoder = decoder
        self.architecture = architecture
        self.code_size = code_size

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(n, 1, 64, 64) float in [0, 1] → reconstruction of the same shape, in (0, 1)."""
        return self.decoder(self.encoder(images))


class _Reshape(nn.Module):
    """(n, c·h·w) → (n, c, h, w)."""

    def __init__(self, *shape: int) -> None:
        super().__init__()
        self.shape = shape

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.reshape(x.shape[0], *self.shape)


def _keras_init(module: nn.Module, generator: torch.Generator) -> None:
    """Keras defaults (AC §3.1): glorot-uniform kernels, zero biases, for every conv and dense layer."""
    for layer in module.modules():
        if isinstance(layer, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)):
            weight = layer.weight
            if isinstance(layer, nn.Linear):
                fan_in, fan_out = weight.shape[1], weight.shape[0]
            else:
                receptive = weight[0, 0].numel()
                fan_in, fan_out = weight.shape[1] * receptive, weight.shape[0] * receptive
                if isinstance(layer, nn.ConvTranspose2d):
                    fan_in, fan_out = fan_out, fan_in
            limit = float(np.sqrt(6.0 / (fan_in + fan_out)))
            with torch.no_grad():
                weight.uniform_(-limit, limit, generator=generator)
                if layer.bias is not None:
                    layer.bias.zero_()


def _paper(code_size: int) -> tuple[nn.Module, nn.Module]:
    """The authors' encoder and decoder (AC §3.2); decoder filters are side²/2 = 32, 128, 512."""
    def conv(c_in: int, c_out: int) -> nn.Conv2d:
        return nn.Conv2d(c_in, c_out, 3, padding=1)

    encoder = nn.Sequential(
        conv(1, 256), nn.ReLU(), nn.MaxPool2d(2),
        conv(256, 128), nn.ReLU(), nn.MaxPool2d(2),
        conv(128, 128), nn.ReLU(), nn.MaxPool2d(2),
        nn.Flatten(), nn.Linear(128 * 8 * 8, code_size), nn.Sigmoid())
    decoder = nn.Sequential(
        nn.Linear(code_size, 64), nn.ReLU(), _Reshape(1, 8, 8),
        conv(1, 32), nn.ReLU(), nn.Upsample(scale_factor=2, mode="nearest"),
        conv(32, 128), nn.ReLU(), nn.Upsample(scale_factor=2, mode="nearest"),
        conv(128, 512), nn.ReLU(), nn.Upsample(scale_factor=2, mode="nearest"),
        conv(512, 1), nn.Sigmoid())
    return encoder, decoder


def _light(code_size: int) -> tuple[nn.Module, nn.Module]:
    """pemj's default: strided convs down, transposed convs up (module docstring)."""
    encoder = nn.Sequential(
        nn.Conv2d(1, 8, 3, stride=2, padding=1), nn.ReLU(),     # 32×32×8
        nn.Conv2d(8, 16, 3, stride=2, padding=1), nn.ReLU(),    # 16×16×16
        nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),   # 8×8×32
        nn.Flatten(), nn.Linear(32 * 8 * 8, code_size), nn.Sigmoid())
    decoder = nn.Sequential(
        nn.Linear(code_size, 32 * 8 * 8), nn.ReLU(), _Reshape(32, 8, 8),
        nn.ConvTranspose2d(32, 16, 4, stride=2, padding=1), nn.ReLU(),   # 16×16×16
        nn.ConvTranspose2d(16, 8, 4, stride=2, padding=1), nn.ReLU(),    # 32×32×8
        nn.ConvTranspose2d(8, 1, 4, stride=2, padding=1), nn.Sigmoid())  # 64×64×1
    return encoder, decoder


def build_cae(architecture: str, code_size: int = 32, seed: int = 0) -> CAE:
    """A Keras-initialised CAE of ``architecture`` (``light`` or ``paper``); weights drawn from ``seed``."""
    if architecture == "paper":
        encoder, decoder = _paper(code_size)
    elif architecture == "light":
        encoder, decoder = _light(code_size)
    else:
        raise PemjError(f"cae.architecture must be one of {', '.join(ARCHITECTURES)}, not {architecture!r}")
    model = CAE(encoder, decoder, architecture, code_size)
    _keras_init(model, torch.Generator().manual_seed(int(seed)))
    return model


def frames_to_tensor(frames: np.ndarray) -> torch.Tensor:
    """uint8 (n, 64, 64) → float32 (n, 1, 64, 64) in [0, 1]."""
    frames = np.asarray(frames)
    if frames.ndim != 3 or frames.shape[1:] != (FRAME_SIZE, FRAME_SIZE):
        raise ValueError(f"frames must have shape (n, {FRAME_SIZE}, {FRAME_SIZE}), not {frames.shape}")
    return torch.from_numpy(np.ascontiguousarray(frames)).unsqueeze(1).float().div_(PIXEL_SCALE)


@contextlib.contextmanager
def _portable_convolutions() -> Iterator[None]:
    """With portable numerics, convolutions on ATen's im2col + MKL (pinned to its COMPATIBLE branch)
    instead of oneDNN, whose JIT kernels choose their blocking by CPU; otherwise nothing changes.
    Measured: 16 frames of the light encoder 4.0 against 1.2-1.7 ms (2-core AMD EPYC)."""
    previous = torch.backends.mkldnn.enabled
    if numerics.portable():
        torch.backends.mkldnn.enabled = False
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = previous


class FrozenEncoder:
    """The frozen encoder on the hot path: uint8 frames → float32 codes in (0, 1).

    ``precision``: ``float32`` (reference), ``channels_last`` (float32 in NHWC memory layout) or
    ``bfloat16`` (autocast; faster on AVX-512/AMX CPUs but codes differ by ~1e-2).
    ``device``: where :meth:`encode` runs (:func:`resolve_device`); on a GPU it uses a copy of the
    encoder there, and ``model`` (the weights, :meth:`decode`) stays on the CPU. ``metadata`` is
    kept, with ``encode_device`` (:func:`describe_device`) added.
    """

    def __init__(self, model: CAE, precision: str = "float32", metadata: Mapping[str, Any] | None = None,
                 device: str | torch.device = "cpu") -> None:
        if precision not in PRECISIONS:
            raise PemjError(f"cae.precision must be one of {', '.join(PRECISIONS)}, not {precision!r}")
        self.model = model.eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.encoder = self.model.encoder
        self.device = torch.device(device)
        if self.device.type != "cpu":
            self.encoder = copy.deepcopy(self.encoder).to(self.device)
        self.precision = precision
        self.code_size = model.code_size
        self.metadata = {**dict(metadata or {}), "encode_device": describe_device(self.device)}
        if precision == "channels_last":
            self.encoder = self.encoder.to(memory_format=torch.channels_last)

    def encode(self, frames: np.ndarray) -> np.ndarray:
        """uint8 (n, 64, 64) → float32 (n, code_size) in (0, 1); n may be 0."""
        frames = np.asarray(frames)
        if frames.ndim == 2:
            frames = frames[None]
        out = np.empty((len(frames), self.code_size), dtype=np.float32)
        with torch.inference_mode(), torch_threads(ENCODE_THREADS), _deterministic_gpu(self.device), \
                _portable_convolutions():
            for start in range(0, len(frames), ENCODE_BATCH):
                x = frames_to_tensor(frames[start:start + ENCODE_BATCH]).to(self.device)
                out[start:start + len(x)] = self._encode_tensor(x).float().cpu().numpy()
        return out

    def _encode_tensor(self, x: torch.Tensor) -> torch.Tensor:
        if self.precision == "channels_last":
            return self.encoder(x.contiguous(memory_format=torch.channels_last))
        if self.precision == "bfloat16":
            with torch.autocast(self.device.type, dtype=torch.bfloat16):
                return self.encoder(x)
        return self.encoder(x)

    def decode(self, codes: np.ndarray) -> np.ndarray:
        """float (n, code_size) codes → float32 (n, 64, 64) reconstructions in (0, 1) (float32 arithmetic)."""
        with torch.inference_mode():
            return self.model.decoder(torch.as_tensor(np.asarray(codes), dtype=torch.float32))[:, 0].numpy()


# ------------------------------------------------------------------------------------------- training

def _reconstruction_mse(model: CAE, frames: np.ndarray, batch: int = 256) -> float:
    """Mean squared pixel error (pixels in [0, 1]) of ``model`` on uint8 frames, on the model's device;
    nan when empty."""
    if len(frames) == 0:
        return float("nan")
    total = 0.0
    model.eval()
    device = next(model.parameters()).device
    with torch.inference_mode():
        for start in range(0, len(frames), batch):
            x = frames_to_tensor(frames[start:start + batch]).to(device)
            total += float(torch.nn.functional.mse_loss(model(x), x, reduction="sum"))
    return total / (len(frames) * FRAME_SIZE * FRAME_SIZE)


def _atomic_torch_save(obj: Any, path: Path) -> None:
    """torch.save to a temporary file beside ``path``, then rename: a kill never leaves half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_writer(path) as stream:
        torch.save(obj, stream)


def _training_signature(config: CAEConfig, n_train: int, n_val: int, seed: int,
                        device: torch.device) -> dict[str, Any]:
    """What a checkpoint must match to be resumed (the epoch count may grow).

    The torch thread count is part of it: it changes the rounding of the convolutions' sums, so
    epochs trained with different counts would give weights that no single setting reproduces. The
    device is too, for the same reason, where it is not the CPU (CPU checkpoints from before the
    device switch carry none and still resume).
    """
    signature = {"architecture": config.architecture, "code_size": config.code_size,
                 "batch_size": config.batch_size, "learning_rate": config.learning_rate, "n_train": int(n_train),
                 "n_val": int(n_val), "seed": int(seed), "threads": training_threads(config)}
    if device.type != "cpu":
        signature["device"] = device.type
    return signature


def training_threads(config: CAEConfig) -> int:
    """The torch thread count pretraining runs with: ``train_threads``, or torch's default for 0."""
    return config.train_threads or torch.get_num_threads()


def train_cae(config: CAEConfig, frames_train: np.ndarray, frames_val: np.ndarray, seed: int,
              progress: Progress | None = None, checkpoint_path: str | Path | None = None,
              device: torch.device | None = None) -> tuple[CAE, dict]:
    """Pretrain a CAE: Adam(lr) on the pixel MSE, ``config.batch_size``, ``config.epochs`` epochs (AC §3.2).

    ``device``: where to train (default: :func:`resolve_device` of ``config.device``); the initial
    weights are drawn on the CPU, and the returned model is on the CPU, whichever device trained it.

    ``frames_train`` / ``frames_val``: uint8 (n, 64, 64). Each epoch visits ``frames_train`` in a
    shuffled order drawn from (seed, epoch), so a resumed run sees the same batches. With
    ``checkpoint_path``, model, optimizer and history are written there (atomically) after every
    epoch, and a later call with the same arguments continues after the last finished epoch.
    Returns (model in eval mode, history) with history = {"epoch", "train_loss", "val_loss",
    "seconds"} lists (losses: mean per-pixel squared error, pixels in [0, 1]).
    """
    frames_train = np.ascontiguousarray(frames_train)
    device = device if device is not None else resolve_device(config.device)
    model = build_cae(config.architecture, config.code_size, seed).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    history: dict[str, list] = {"epoch": [], "train_loss": [], "val_loss": [], "seconds": []}
    signature = _training_signature(config, len(frames_train), len(frames_val), seed, device)
    start_epoch = 0
    checkpoint = Path(checkpoint_path).expanduser() if checkpoint_path else None
    if checkpoint is not None and checkpoint.is_file():
        state = _read_checkpoint(checkpoint, signature)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        history = state["history"]
        start_epoch = int(state["epoch"])
    n = len(frames_train)
    steps_per_epoch = -(-n // config.batch_size)
    total = steps_per_epoch * config.epochs
    done = steps_per_epoch * min(start_epoch, config.epochs)
    if progress is not None:
        progress(done, total)
    with torch_threads(training_threads(config)), _deterministic_gpu(device):
        _run_epochs(model, optimizer, history, config, frames_train, frames_val, seed, signature, start_epoch,
                    done, total, progress, checkpoint)
    return model.to("cpu").eval(), history


def _run_epochs(model: CAE, optimizer: torch.optim.Optimizer, history: dict, config: CAEConfig,
                frames_train: np.ndarray, frames_val: np.ndarray, seed: int, signature: Mapping[str, Any],
                start_epoch: int, done: int, total: int, progress: Progress | None,
                checkpoint: Path | None) -> None:
    """Epochs ``start_epoch`` .. ``config.epochs`` − 1 of :func:`train_cae`, checkpointing after each."""
    n = len(frames_train)
    device = next(model.parameters()).device
    for epoch in range(start_epoch, config.epochs):
        began = time.perf_counter()
        order = np.random.default_rng([int(seed), epoch]).permutation(n)
        model.train()
        loss_sum = 0.0
        for start in range(0, n, config.batch_size):
            x = frames_to_tensor(frames_train[np.sort(order[start:start + config.batch_size])]).to(device)
            loss = torch.nn.functional.mse_loss(model(x), x)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            loss_sum += float(loss.detach()) * len(x)
            done += 1
            if progress is not None:
                progress(done, total)
        history["epoch"].append(epoch + 1)
        history["train_loss"].append(loss_sum / max(n, 1))
        history["val_loss"].append(_reconstruction_mse(model, frames_val))
        history["seconds"].append(time.perf_counter() - began)
        if checkpoint is not None:
            _atomic_torch_save({"format": WEIGHTS_FORMAT + "-checkpoint", "signature": signature,
                                "epoch": epoch + 1, "model": model.state_dict(),
                                "optimizer": optimizer.state_dict(), "history": history}, checkpoint)


def _read_checkpoint(path: Path, signature: Mapping[str, Any]) -> dict:
    """A training checkpoint that matches ``signature``; one-line PemjError otherwise."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch.load raises many types for a damaged file
        raise PemjError(f"CAE checkpoint {path} is corrupt or truncated ({type(error).__name__}); "
                        f"delete it to train from scratch") from None
    if not isinstance(state, dict) or state.get("format") != WEIGHTS_FORMAT + "-checkpoint":
        raise PemjError(f"{path} is not a pemj CAE checkpoint; delete it to train from scratch")
    if state.get("signature") != dict(signature):
        raise PemjError(f"CAE checkpoint {path} was made with other settings ({state.get('signature')}); "
                        f"delete it or train into another folder")
    return state


# ------------------------------------------------------------------------------------------- files

def save_cae(model: CAE, path: str | Path, metadata: Mapping[str, Any] | None = None) -> Path:
    """Write weights + ``metadata`` (JSON-like: str, int, float, lists, dicts) atomically; return the path."""
    path = Path(path).expanduser()
    payload = {"format": WEIGHTS_FORMAT, "version": WEIGHTS_VERSION, "architecture": model.architecture,
               "code_size": model.code_size, "state_dict": model.state_dict(), "metadata": dict(metadata or {})}
    _atomic_torch_save(payload, path)
    return path


def load_cae(path: str | Path, expected: Mapping[str, Any] | None = None) -> tuple[CAE, dict]:
    """Read :func:`save_cae` output → (model in eval mode, metadata).

    ``expected``: keys among ``architecture``, ``code_size`` and any metadata key (e.g.
    ``scene_hash``) whose values the file must have. Every failure is a one-line PemjError.
    """
    path = Path(path).expanduser()
    retrain = "retrain it with `pemj train-cae`"
    if not path.is_file():
        raise PemjError(f"CAE weights file {path} does not exist; {retrain} or fix cae.weights")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch.load raises many types for a damaged file
        raise PemjError(f"CAE weights file {path} is corrupt or truncated ({type(error).__name__}); "
                        f"{retrain}") from None
    if not isinstance(payload, dict) or payload.get("format") != WEIGHTS_FORMAT:
        raise PemjError(f"{path} is not a pemj CAE weights file; {retrain}")
    if payload.get("version") != WEIGHTS_VERSION:
        raise PemjError(f"CAE weights file {path} has version {payload.get('version')}, this pemj reads "
                        f"{WEIGHTS_VERSION}; {retrain}")
    metadata = dict(payload.get("metadata") or {})
    found = {"architecture": payload.get("architecture"), "code_size": payload.get("code_size"), **metadata}
    for key, value in (expected or {}).items():
        if found.get(key) != value:
            raise PemjError(f"CAE weights file {path} has {key} {found.get(key)!r}, this run needs {value!r}; "
                            f"{retrain} or point cae.weights at matching weights")
    model = build_cae(str(payload["architecture"]), int(payload["code_size"]))
    try:
        model.load_state_dict(payload["state_dict"])
    except (RuntimeError, KeyError, TypeError) as error:
        raise PemjError(f"CAE weights file {path} does not fit the {payload['architecture']} architecture "
                        f"({type(error).__name__}); {retrain}") from None
    return model.eval(), metadata


# ------------------------------------------------------------------------------------------- cache

def dataset_fingerprint(dataset: Any) -> str:
    """SHA-256 (16 hex) of the frames and test indices: which data a CAE was trained on
    (:func:`pemj.common.fingerprint.frames_fingerprint`); for a test-set file, the whole scan's, which it records
    (``manifest["test_set_of"]``)."""
    whole = (getattr(dataset, "manifest", None) or {}).get("test_set_of")
    if whole:
        return str(whole["fingerprint"])
    return frames_fingerprint(dataset.frames, dataset.test_indices)


def cae_cache_path(config: Config, dataset: Any, fingerprint: str | None = None) -> Path:
    """Cache file of the CAE for this architecture, epochs, seed and dataset.

    Named ``cae-<architecture>-e<epochs>-s<seed>-<scene hash>-<data fingerprint>.pt`` under
    ``$PEMJ_CACHE/cae`` (default ``~/.cache/pemj/cae``): the scene hash alone would confuse the
    tiny test scan with the full one, so the data fingerprint is part of the name.
    """
    from pemj.common.cache import cache_dir

    c = config.cae
    scene = dataset.manifest.get("scene_hash") or "noscene"
    fingerprint = fingerprint or dataset_fingerprint(dataset)
    return cache_dir() / "cae" / f"cae-{c.architecture}-e{c.epochs}-s{c.seed}-{scene}-{fingerprint}.pt"


def train_and_save(config: Config, dataset: Any, path: Path, progress: Progress | None = None,
                   fingerprint: str | None = None) -> tuple[CAE, dict, dict]:
    """Train on the dataset minus its test set (validate on the test set), on ``cae.device``; save to ``path``.

    The per-epoch checkpoint lives beside ``path`` (``<name>.ckpt``) and is removed once the
    weights are written. Returns (model, history, metadata); ``metadata["train_device"]`` names the
    device that trained it (:func:`describe_device`).
    """
    train = dataset.train_indices()
    test = np.unique(dataset.test_indices)
    checkpoint = path.with_name(path.name + ".ckpt")
    device = resolve_device(config.cae.device)
    began = time.perf_counter()
    model, history = train_cae(config.cae, dataset.frames[train], dataset.frames[test], config.cae.seed,
                               progress=progress, checkpoint_path=checkpoint, device=device)
    metadata = {"scene_hash": dataset.manifest.get("scene_hash"),
                "dataset_fingerprint": fingerprint or dataset_fingerprint(dataset),
                "epochs": config.cae.epochs, "seed": config.cae.seed, "batch_size": config.cae.batch_size,
                "learning_rate": config.cae.learning_rate, "n_train": int(len(train)),
                "train_loss": history["train_loss"], "val_loss": history["val_loss"],
                "seconds": history["seconds"], "wall_seconds_last_call": time.perf_counter() - began,
                "torch": str(torch.__version__), "torch_threads": training_threads(config.cae),
                "train_device": describe_device(device)}
    save_cae(model, path, metadata)
    checkpoint.unlink(missing_ok=True)
    return model, history, metadata


SHIPPED_DIR = Path(__file__).resolve().parents[1] / "data"
"""CAE weights that ship with pemj (package data), named as :func:`cae_cache_path` names them: the default
scene's default CAE, so that a first run need not pretrain one (results/cae-wide/)."""


def weights_file(name: str | Path) -> Path:
    """The CAE weights file ``cae.weights`` names, absolute: the path as given when it exists, else the shipped CAE
    of that file name (:data:`SHIPPED_DIR`) when there is one, else the path as given (which :func:`load_cae`
    then names as missing). So a config that names a shipped CAE by its file name runs from any folder."""
    given = Path(name).expanduser()
    if given.is_file():
        return given.resolve()
    shipped = SHIPPED_DIR / given.name
    if given.name == str(name) and shipped.is_file():
        return shipped
    return given.resolve()


def ensure_cae(config: Config, dataset: Any, progress: Progress | None = None,
               weights: Path | None = None) -> FrozenEncoder:
    """The frozen encoder a run uses.

    ``weights`` (the run's resolved ``cae.weights``, :func:`pemj.experiment.preparation.resolve`) or else
    ``cae.weights`` set: that file, checked against the architecture, code size and the dataset's
    scene hash. Otherwise the cache file :func:`cae_cache_path`; else the shipped file of the same name
    (:data:`SHIPPED_DIR`: same architecture, epochs, seed, scene and dataset fingerprint); else one
    trained now (resuming a killed training from its checkpoint). The encoder's ``metadata`` records
    ``cae_file``, ``cae_source`` (``given``, ``cached``, ``shipped`` or ``trained``) and ``encode_device``;
    ``train_device`` is the file's own record (absent from files trained before the device switch).
    Training and encoding run on ``cae.device`` (:func:`resolve_device`).
    """
    c = config.cae
    device = resolve_device(c.device)
    scene = dataset.manifest.get("scene_hash")
    expected: dict[str, Any] = {"architecture": c.architecture, "code_size": c.code_size}
    given = weights if weights is not None else weights_file(c.weights) if c.weights else None
    if given:
        if scene:
            expected["scene_hash"] = scene
        model, metadata = load_cae(given, expected)
        return FrozenEncoder(model, c.precision, {**metadata, "cae_file": str(given), "cae_source": "given"},
                             device)
    fingerprint = dataset_fingerprint(dataset)
    path = cae_cache_path(config, dataset, fingerprint)
    shipped = SHIPPED_DIR / path.name
    if path.is_file():
        model, metadata = load_cae(path, {**expected, "dataset_fingerprint": fingerprint})
        source = "cached"
    elif shipped.is_file():
        model, metadata = load_cae(shipped, {**expected, "dataset_fingerprint": fingerprint})
        path, source = shipped, "shipped"
    elif dataset.manifest.get("test_set_of"):
        raise PemjError(f"no CAE {path.name} is cached or shipped, and a scan's test-set file cannot train one; "
                        "make the scan first (pemj dataset with the run's config), which trains it on the next run")
    else:
        model, _, metadata = train_and_save(config, dataset, path, progress, fingerprint)
        source = "trained"
    return FrozenEncoder(model, c.precision, {**metadata, "cae_file": str(path), "cae_source": source}, device)
