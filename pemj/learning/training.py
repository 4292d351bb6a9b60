"""Online training of F and I: one epoch of minibatch Adadelta per iteration (AC §3.6).

The authors call Keras ``fit(epochs=1, batch_size=16, shuffle=True)`` on F, then on I, every
iteration, over the 16 newest samples stacked with the whole episodic memory (≤ 1,016 samples,
≤ 64 minibatch steps per model). Done naively in torch that costs about 190 ms on a 2-core CPU;
:class:`OnlineLearner` runs it on one of two update paths:

* the compiled epoch (``models.gradients: hand``, the default): the whole epoch, every minibatch of F and I,
  forward, the derived backward pass and Adadelta, is one numba-compiled call (:mod:`pemj.learning.epoch`),
  ~10 ms. With the authors' linear inverse model the last two dense layers of I (320→320→2, no dropout
  between them) are contracted through their product ``W4 @ W3``, which gives the same gradients as the
  layer-by-layer chain rule at an eighth of the arithmetic;
* autograd (``models.gradients: autograd``): torch's autograd through the modules' own forward, and the
  Adadelta step as torch element-wise ops. It is the reference: any changed model can use it, no gradient
  needs deriving, and ``tests/test_epoch.py`` checks the compiled epoch against it.

Both keep every parameter of F and I as a view into ONE flat float buffer (gradients in a second one), so the
Adadelta step is one pass over one vector per model and minibatch, and both draw each epoch's shuffles and
dropout masks up front from one seeded generator (:meth:`OnlineLearner.draw_epoch`), so the same seed gives the
same draws on either path.

Two more paths existed until tag ``last-torch-ops-path`` (commit 0b45a5e): the derived backward pass as torch
ops, with and without a C Adadelta kernel (``models.compiled_epoch: false``, ``models.compiled_adadelta``).
Runs made on them (``results/grid-v1``, ``grid-v2``, ``worlds-v2``, ``thresholds``) are read, plotted and
reported as before; to resume or verify one, check out that tag.

The maths is Keras-1 minibatch Adadelta on the Keras MSE loss (mean over output dimensions and
over the minibatch): a ← ρa + (1−ρ)g², Δ = g·sqrt(d+ε)/sqrt(a+ε), d ← ρd + (1−ρ)Δ², p ← p − lr·Δ,
the same form as ``torch.optim.Adadelta``; ``tests/test_training.py`` checks the parameters
against an autograd + ``torch.optim.Adadelta`` reference fed the same batches and masks.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import os
import platform
import re
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import torch

from pemj.common import numerics
from pemj.common.config import REMOVED_PATH_MESSAGE, ModelsConfig
from pemj.common.errors import PemjError
from pemj.learning.epoch import numba_version, run_epoch
from pemj.learning.models import MOTOR_SIZE, build_models
from pemj.common.seeding import Seeds

UPDATE_THREADS = 1
"""Torch threads during updates, predictions and evaluations: the tensors are too small for a second
thread to pay, and on a busy CPU two spinning OpenMP threads cost 10-60x (docs/learning.md)."""


def _cpu_model() -> str:
    """The CPU model name (first 'model name' of /proc/cpuinfo, else platform's), for run records."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _captured_stdout(action: Callable[[], Any]) -> str:
    """What C code writes to file descriptor 1 while ``action`` runs (MKL prints its verbose lines there)."""
    sys.stdout.flush()
    with tempfile.TemporaryFile() as sink:
        saved = os.dup(1)
        os.dup2(sink.fileno(), 1)
        try:
            action()
        finally:
            os.dup2(saved, 1)
            os.close(saved)
        sink.seek(0)
        return sink.read().decode(errors="replace")


@functools.lru_cache(maxsize=1)
def torch_kernels() -> dict[str, Any]:
    """Which kernels torch runs here, read back from torch itself: ``capability`` (ATen's vectorised
    kernels: DEFAULT, AVX2, AVX512…), ``mkl_cnr`` and ``mkl_path`` (MKL's reproducibility branch and
    code path, from its verbose line for one small product) and ``encoder_convolutions``."""
    found: dict[str, Any] = {"capability": torch.backends.cpu.get_cpu_capability(), "mkl_cnr": "n/a",
                             "mkl_path": "n/a"}
    if torch.backends.mkl.is_available():
        a, b = torch.ones(4, 8), torch.ones(8, 4)

        def product() -> None:
            with torch.backends.mkl.verbose(torch.backends.mkl.VERBOSE_ON), torch_threads(UPDATE_THREADS):
                torch.mm(a, b)

        text = _captured_stdout(product)
        cnr = re.search(r"CNR:(\S+)", text)
        path = re.search(r"for Intel\(R\) 64 architecture (.*?) processors", text)
        found["mkl_cnr"] = cnr.group(1) if cnr else "unreported"
        found["mkl_path"] = path.group(1).strip() if path else "unreported"
    onednn = torch.backends.mkldnn.is_available() and not numerics.portable()
    found["encoder_convolutions"] = "oneDNN" if onednn else "ATen im2col + BLAS"
    return found


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` torch intra-op threads, restoring the previous count after."""
    previous = torch.get_num_threads()
    if previous != n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if previous != n:
            torch.set_num_threads(previous)


@dataclass
class EpochDraws:
    """The random draws of one online epoch over n samples.

    ``forward_order`` and ``inverse_order``: (n,) int64 permutations (F's and I's shuffles).
    ``keeps``: one (n, width) bool array per dropout layer of I, row j for the j-th sample in I's
    shuffled order, True where the unit is kept; ``keep_scale``: 1/(1 − rate), the kept units' factor
    (inverted dropout), in the learner's dtype. :attr:`masks` gives them as the torch paths use them.
    """

    forward_order: torch.Tensor
    inverse_order: torch.Tensor
    keeps: list[np.ndarray]
    keep_scale: np.floating

    @functools.cached_property
    def masks(self) -> list[torch.Tensor]:
        """One (n, width) tensor of the scale's dtype per dropout layer: 0 (dropped) or ``keep_scale``."""
        return [torch.from_numpy(keep * self.keep_scale) for keep in self.keeps]


class OnlineLearner:
    """F (motor → code) and I (code → motor) with their Adadelta state and training randomness.

    ``seed`` seeds two named torch streams: ``models.init`` (glorot-uniform weights) and
    ``models.train`` (shuffles and dropout masks). Arrays in and out are numpy; motor values are
    normalised commands (nominally [0, 1]), codes are CAE codes in (0, 1).
    """

    def __init__(self, config: ModelsConfig, seed: int, code_size: int = 32, motor_size: int = MOTOR_SIZE,
                 dtype: torch.dtype = torch.float32) -> None:
        if not 0.0 <= config.inverse_dropout < 1.0:
            raise ValueError(f"models.inverse_dropout must lie in [0, 1), not {config.inverse_dropout}")
        if config.gradients == "hand" and not config.compiled_epoch:
            raise PemjError(REMOVED_PATH_MESSAGE)
        self.config = config
        self.code_size = int(code_size)
        self.dtype = dtype
        seeds = Seeds(seed)
        self.motor_size = int(motor_size)
        """N, the body's actuators: the width of F's input and I's output."""
        forward, inverse = build_models(config, seeds.torch_seed("models.init"), code_size, self.motor_size)
        self.forward = forward.to(dtype).eval()
        self.inverse = inverse.to(dtype).eval()
        self.rng = seeds.generator("models.train")
        self._flatten()
        self._autograd = config.gradients == "autograd"
        self._fuse_tail = config.inverse_activation == "linear" and len(self.inverse.layers) >= 2 and not self._autograd
        bounds = ((0, self.n_forward_params), (self.n_forward_params, self.flat.numel()))
        buffers = (self.flat, self.grad, self.acc_grad, self.acc_delta, self._tmp1, self._tmp2)
        self._segments = [tuple(b[lo:hi] for b in buffers) for lo, hi in bounds]
        self._flat_address = self.flat.data_ptr()
        if not self._autograd:
            self._layer_tables = (self._layer_table(self.forward), self._layer_table(self.inverse))

    # ----------------------------------------------------------------------------------- layout

    def _flatten(self) -> None:
        """Make every parameter of F and I a view into ``self.flat``; gradients into ``self.grad``."""
        params = list(self.forward.parameters()) + list(self.inverse.parameters())
        self.flat = torch.cat([p.detach().reshape(-1) for p in params]).to(self.dtype)
        self.grad = torch.zeros_like(self.flat)
        self.acc_grad = torch.zeros_like(self.flat)
        self.acc_delta = torch.zeros_like(self.flat)
        self._tmp1 = torch.zeros_like(self.flat)
        self._tmp2 = torch.zeros_like(self.flat)
        grads = []
        offset = 0
        for p in params:
            n = p.numel()
            p.requires_grad_(False)
            p.data = self.flat[offset:offset + n].view(p.shape)
            grads.append(self.grad[offset:offset + n].view(p.shape))
            offset += n
        self.n_forward_params = sum(p.numel() for p in self.forward.parameters())
        n_forward = len(list(self.forward.parameters()))
        self._fw_grads, self._inv_grads = grads[:n_forward], grads[n_forward:]

    def _layer_table(self, model: torch.nn.Module) -> np.ndarray:
        """(L, 4) int64 rows ``(weight offset, bias offset, outputs, inputs)`` of ``model``'s dense layers in
        ``self.flat``, for :func:`pemj.learning.epoch.run_epoch`."""
        base, size = self.flat.data_ptr(), self.flat.element_size()
        return np.array([[(layer.weight.data_ptr() - base) // size, (layer.bias.data_ptr() - base) // size,
                          layer.weight.shape[0], layer.weight.shape[1]] for layer in model.layers], np.int64)

    # ----------------------------------------------------------------------------------- draws

    def draw_epoch(self, n: int) -> EpochDraws:
        """Draw the shuffles and dropout masks of one epoch over ``n`` samples (advances the RNG)."""
        rng = self.rng
        forward_order = torch.from_numpy(rng.permutation(n))
        inverse_order = torch.from_numpy(rng.permutation(n))
        rate = self.inverse.dropout_rate
        widths = [self.inverse.layers[i].weight.shape[0] for i in range(len(self.inverse.dropouts))]
        keeps = [rng.random((n, width), dtype=np.float32) >= rate for width in widths]
        scale = self.flat.numpy().dtype.type(1.0 / (1.0 - rate))
        return EpochDraws(forward_order, inverse_order, keeps, scale)

    # ----------------------------------------------------------------------------------- update

    def update(self, motor: np.ndarray, codes: np.ndarray) -> dict[str, float]:
        """One epoch of minibatch Adadelta for F (motor → codes) and I (codes → motor).

        ``motor``: (n, N) normalised commands; ``codes``: (n, code_size) in (0, 1); n ≥ 1.
        Batches of ``config.batch_size`` (the last one smaller), shuffled per model.
        Returns ``{"forward_loss", "inverse_loss", "batches"}``: the Keras epoch losses (per-element
        MSE, sample-weighted mean over the epoch's batches, before each step's update).
        """
        motor_t, codes_t = self._as_pair(motor, codes)
        n = motor_t.shape[0]
        if n == 0:
            return {"forward_loss": float("nan"), "inverse_loss": float("nan"), "batches": 0}
        draws = self.draw_epoch(n)
        return self.update_with(motor_t, codes_t, draws)

    def update_with(self, motor: torch.Tensor, codes: torch.Tensor, draws: EpochDraws) -> dict[str, float]:
        """:meth:`update` with given draws (tensors of this learner's dtype)."""
        with torch_threads(UPDATE_THREADS):  # two threads cost 10-60x on a busy CPU at these sizes
            if self._autograd:
                return self._autograd_update(motor, codes, draws)
            return self._compiled_update(motor, codes, draws)

    def _compiled_update(self, motor: torch.Tensor, codes: torch.Tensor, draws: EpochDraws) -> dict[str, float]:
        """:meth:`update_with` as one call of the compiled epoch (:func:`pemj.learning.epoch.run_epoch`)."""
        if self.flat.data_ptr() != self._flat_address:
            raise RuntimeError("the flat parameter buffer was reallocated; the layer tables would point into freed "
                               "memory (OnlineLearner must keep self.flat in place)")
        cfg = self.config
        fw_diff, inv_diff = run_epoch(
            self.flat.numpy(), self.acc_grad.numpy(), self.acc_delta.numpy(), *self._layer_tables,
            motor.contiguous().numpy(), codes.contiguous().numpy(), draws.forward_order.numpy(),
            draws.inverse_order.numpy(), draws.keeps, draws.keep_scale, cfg.batch_size,
            self.inverse.hidden_activation, self._fuse_tail, cfg.rho, cfg.epsilon, cfg.learning_rate)
        batches = -(-motor.shape[0] // cfg.batch_size)
        return {"forward_loss": float(torch.from_numpy(fw_diff).square().mean()),
                "inverse_loss": float(torch.from_numpy(inv_diff).square().mean()), "batches": batches}

    def _autograd_update(self, motor: torch.Tensor, codes: torch.Tensor, draws: EpochDraws) -> dict[str, float]:
        """:meth:`update_with` through autograd: F's k-th minibatch step, then I's, for every minibatch."""
        n = motor.shape[0]
        bs = self.config.batch_size
        fw_x = motor.index_select(0, draws.forward_order).split(bs)
        fw_t = codes.index_select(0, draws.forward_order).split(bs)
        inv_x = codes.index_select(0, draws.inverse_order).split(bs)
        inv_t = motor.index_select(0, draws.inverse_order).split(bs)
        masks = list(zip(*(m.split(bs) for m in draws.masks))) or [()] * len(fw_x)
        fw_diff = torch.empty(n, self.code_size, dtype=self.dtype)
        inv_diff = torch.empty(n, self.motor_size, dtype=self.dtype)
        fw_diffs, inv_diffs = fw_diff.split(bs), inv_diff.split(bs)
        for k in range(len(fw_x)):
            self._forward_step(fw_x[k], fw_t[k], fw_diffs[k])
            self._adadelta(0)
            self._inverse_step(inv_x[k], inv_t[k], masks[k], inv_diffs[k])
            self._adadelta(1)
        return {"forward_loss": float(fw_diff.square().mean()), "inverse_loss": float(inv_diff.square().mean()),
                "batches": len(fw_x)}

    def _autograd_gradients(self, model: torch.nn.Module, loss_of: Callable[[], torch.Tensor]) -> None:
        """Gradients of ``loss_of()`` with respect to ``model``'s parameters, by autograd, into their
        views of ``self.grad``."""
        params = list(model.parameters())
        grads = self._fw_grads if model is self.forward else self._inv_grads
        for param in params:
            param.requires_grad_(True)
        try:
            with torch.enable_grad():
                computed = torch.autograd.grad(loss_of(), params)
        finally:
            for param in params:
                param.requires_grad_(False)
        for grad, value in zip(grads, computed):
            grad.copy_(value)

    def _forward_step(self, x: torch.Tensor, t: torch.Tensor, diff: torch.Tensor) -> None:
        """Gradients of F's minibatch MSE (x: (rows, N) motor, t: (rows, code_size) codes) into ``self.grad``,
        through :class:`~pemj.learning.models.ForwardModel`'s own forward; prediction − target into ``diff``."""

        def loss() -> torch.Tensor:
            prediction = self.forward(x)
            diff.copy_(prediction.detach() - t)
            return torch.nn.functional.mse_loss(prediction, t)

        self._autograd_gradients(self.forward, loss)

    def _inverse_step(self, x: torch.Tensor, t: torch.Tensor, masks: list[torch.Tensor] | tuple,
                      diff: torch.Tensor) -> None:
        """Gradients of I's minibatch MSE (x: codes, t: motor) into ``self.grad`` through
        :meth:`~pemj.learning.models.InverseModel.forward_with_masks` with the epoch's dropout masks."""

        def loss() -> torch.Tensor:
            prediction = self.inverse.forward_with_masks(x, list(masks))
            diff.copy_(prediction.detach() - t)
            return torch.nn.functional.mse_loss(prediction, t)

        self._autograd_gradients(self.inverse, loss)

    def _adadelta(self, segment: int) -> None:
        """Keras-1 Adadelta as torch element-wise ops on segment 0 (F's parameters) or 1 (I's) of the flat
        buffers: Δ = g·sqrt((d+ε)/(a+ε)) (one square root instead of two: equal up to rounding)."""
        rho, eps, lr = self.config.rho, self.config.epsilon, self.config.learning_rate
        p, g, a, d, tmp1, tmp2 = self._segments[segment]
        a.mul_(rho).addcmul_(g, g, value=1.0 - rho)
        step = torch.add(d, eps, out=tmp1)
        step.div_(torch.add(a, eps, out=tmp2)).sqrt_().mul_(g)
        d.mul_(rho).addcmul_(step, step, value=1.0 - rho)
        p.add_(step, alpha=-lr)

    # ----------------------------------------------------------------------------------- use

    def _as_pair(self, motor: np.ndarray, codes: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Validate and convert (n, N) motor and (n, code_size) codes to contiguous tensors."""
        motor = np.asarray(motor)
        codes = np.asarray(codes)
        if motor.ndim != 2 or motor.shape[1] != self.motor_size:
            raise ValueError(f"motor must have shape (n, {self.motor_size}), not {motor.shape}")
        if codes.ndim != 2 or codes.shape[1] != self.code_size:
            raise ValueError(f"codes must have shape (n, {self.code_size}), not {codes.shape}")
        if motor.shape[0] != codes.shape[0]:
            raise ValueError(f"motor and codes differ in length: {motor.shape[0]} vs {codes.shape[0]}")
        return self._tensor(motor), self._tensor(codes)

    def _tensor(self, array: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(array), dtype=self.dtype)

    def predict_forward(self, motor: np.ndarray) -> np.ndarray:
        """F: (n, N) normalised motor → (n, code_size) float32 predicted codes in (0, 1)."""
        with torch.no_grad(), torch_threads(UPDATE_THREADS):
            return self.forward(self._tensor(np.atleast_2d(motor))).to(torch.float32).numpy()

    def predict_inverse(self, codes: np.ndarray) -> np.ndarray:
        """I: (n, code_size) codes → (n, N) float32 normalised motor commands (dropout off)."""
        with torch.no_grad(), torch_threads(UPDATE_THREADS):
            return self.inverse(self._tensor(np.atleast_2d(codes))).to(torch.float32).numpy()

    @property
    def update_path(self) -> dict[str, Any]:
        """Which arithmetic the updates run: ``{"kind": "compiled-epoch", "numba", "cpu"}`` (``models.gradients:
        hand``) or ``{"kind": "autograd", "torch", "cpu"}`` (``models.gradients: autograd``). The two paths, or
        one path on two CPUs (numba compiles for the host), agree only up to the last bits, so run.json and the
        checkpoint record it. Runs made before tag ``last-torch-ops-path`` may record ``"c-kernel"`` or
        ``"torch"`` (the removed paths)."""
        if self._autograd:
            return {"kind": "autograd", "torch": torch.__version__, "cpu": _cpu_model()}
        return {"kind": "compiled-epoch", "numba": numba_version(), "cpu": _cpu_model()}

    @property
    def uses_compiled_kernels(self) -> bool:
        """True when compiled code runs the update (the compiled epoch); False on the autograd path."""
        return not self._autograd

    def evaluate(self, motor_test: np.ndarray, codes_test: np.ndarray) -> tuple[float, float]:
        """(forward MSE, inverse MSE) on a test set, as the authors define them (AC §8.2).

        Squared error summed over output dimensions (32 for F, 2 for I), averaged over the n
        test samples: forward = (1/n) Σᵢ ‖F(mᵢ) − sᵢ‖², inverse = (1/n) Σᵢ ‖I(sᵢ) − mᵢ‖².
        """
        motor_t, codes_t = self._as_pair(motor_test, codes_test)
        with torch.no_grad(), torch_threads(UPDATE_THREADS):
            fw = (self.forward(motor_t) - codes_t).square_().sum() / motor_t.shape[0]
            inv = (self.inverse(codes_t) - motor_t).square_().sum() / motor_t.shape[0]
        return float(fw), float(inv)

    # ----------------------------------------------------------------------------------- state

    def state(self) -> dict:
        """Parameters, Adadelta accumulators and RNG state (tensors, copies) for bit-identical resume."""
        return {"params": self.flat.clone(), "acc_grad": self.acc_grad.clone(),
                "acc_delta": self.acc_delta.clone(), "rng": copy.deepcopy(self.rng.bit_generator.state),
                "layout": self._layout()}

    def restore(self, state: dict) -> None:
        """Load a :meth:`state` dict taken from a learner of the same configuration."""
        if state.get("layout") != self._layout():
            raise ValueError(f"learner state has layout {state.get('layout')}, expected {self._layout()}")
        self.flat.copy_(state["params"])
        self.acc_grad.copy_(state["acc_grad"])
        self.acc_delta.copy_(state["acc_delta"])
        self.rng.bit_generator.state = copy.deepcopy(state["rng"])

    def _layout(self) -> list:
        """Parameter shapes and the inverse activation: what makes two states compatible."""
        shapes = [list(p.shape) for p in (*self.forward.parameters(), *self.inverse.parameters())]
        return [shapes, self.config.inverse_activation, str(self.dtype)]
