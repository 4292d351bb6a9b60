"""Online training of F and I: one epoch of minibatch Adadelta per iteration (AC §3.6).

The authors call Keras ``fit(epochs=1, batch_size=16, shuffle=True)`` on F, then on I, every
iteration, over the 16 newest samples stacked with the whole episodic memory (≤ 1,016 samples,
≤ 64 minibatch steps per model). Done naively in torch that costs about 190 ms on a 2-core CPU;
:class:`OnlineLearner` does the same maths in a few milliseconds, on one of two paths:

* ``models.compiled_epoch`` (the default): the whole epoch, every minibatch of F and I, forward,
  backward and Adadelta, is one numba-compiled call (:mod:`pemj.learning.epoch`), ~10 ms;
* the torch-ops path (``compiled_epoch: false``, and every run made before that key existed), ~20 ms,
  described below; it is also the reference the compiled epoch is tested against.

The torch-ops path:

* all parameters of F and I are views into ONE flat float buffer, their gradients views into a
  second one, so the Adadelta step is a handful of element-wise ops on one vector per minibatch
  (F's and I's k-th steps share it: the update is element-wise, so this changes nothing);
* forward and backward are written out by hand (no autograd) into preallocated buffers with
  ``out=`` and in-place ops;
* with the authors' linear inverse model, the last two dense layers of I (320→320→2, no dropout
  between them) are contracted through their product ``W4 @ W3`` (2 × 320), which gives the same
  gradients as the layer-by-layer chain rule at an eighth of the arithmetic;
* each epoch's shuffles and dropout masks are drawn up front from one seeded torch generator.

The maths is Keras-1 minibatch Adadelta on the Keras MSE loss (mean over output dimensions and
over the minibatch): a ← ρa + (1−ρ)g², Δ = g·sqrt(d+ε)/sqrt(a+ε), d ← ρd + (1−ρ)Δ², p ← p − lr·Δ,
the same form as ``torch.optim.Adadelta``; ``tests/test_training.py`` checks the parameters
against an autograd + ``torch.optim.Adadelta`` reference fed the same batches and masks.
"""

from __future__ import annotations

import contextlib
import copy
import ctypes
import functools
import hashlib
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import torch

from pemj.common import numerics
from pemj.common.config import ModelsConfig
from pemj.learning.epoch import numba_version, run_epoch
from pemj.learning.models import MOTOR_SIZE, build_models
from pemj.common.seeding import Seeds

RANK2_MOTOR_SIZE = 2
"""The rank-2 Adadelta kernel steps I's W3 from a gradient of rank N; it is compiled for N = 2 (the gantry), and
other bodies form the gradient instead."""
UPDATE_THREADS = 1
"""Torch threads during updates, predictions and evaluations: the tensors are too small for a second
thread to pay, and on a busy CPU two spinning OpenMP threads cost 10-60x (docs/learning.md)."""


ADADELTA_C = r"""
#include <math.h>
void adadelta(float *restrict p, const float *restrict g, float *restrict a, float *restrict d,
              long n, float rho, float eps, float lr) {
    const float keep = 1.0f - rho;
    for (long i = 0; i < n; ++i) {
        float gi = g[i];
        float ai = rho * a[i] + keep * (gi * gi);
        float step = sqrtf((d[i] + eps) / (ai + eps)) * gi;
        a[i] = ai;
        d[i] = rho * d[i] + keep * (step * step);
        p[i] -= lr * step;
    }
}

/* The same step for a block whose gradient is the rank-2 product g[i][j] = u0[i] v0[j] + u1[i] v1[j]
   (rows x cols, row-major), computed in place instead of read from memory. */
void adadelta_rank2(float *restrict p, float *restrict a, float *restrict d, const float *restrict u0,
                    const float *restrict u1, const float *restrict v0, const float *restrict v1,
                    long rows, long cols, float rho, float eps, float lr) {
    const float keep = 1.0f - rho;
    for (long i = 0; i < rows; ++i) {
        const float x0 = u0[i], x1 = u1[i];
        float *restrict pi = p + i * cols, *restrict ai = a + i * cols, *restrict di = d + i * cols;
        for (long j = 0; j < cols; ++j) {
            float gi = x0 * v0[j] + x1 * v1[j];
            float an = rho * ai[j] + keep * (gi * gi);
            float step = sqrtf((di[j] + eps) / (an + eps)) * gi;
            ai[j] = an;
            di[j] = rho * di[j] + keep * (step * step);
            pi[j] -= lr * step;
        }
    }
}
"""
"""One fused pass of Keras-1 Adadelta over float32 vectors (p, g, a, d of length n), and the same
for a block whose gradient is a rank-2 outer product (the linear inverse model's 320×320 layer).

The step is bound by its square root and division, not by memory: fused it costs ~60 µs for
F+I's 135,906 parameters on one core, the same ten torch element-wise ops ~200-330 µs."""

_X86_FLAGS = ("-mprefer-vector-width=512",) if platform.machine().lower() in ("x86_64", "amd64") else ()
"""GCC's x86-only hint to use full-width AVX-512 registers; other CPUs get no such flag."""
_CC_FLAGS = ("-O3", "-march=native", *_X86_FLAGS, "-fno-math-errno", "-ffp-contract=off", "-shared", "-fPIC")
"""No fast-math and no FMA contraction: IEEE arithmetic, so the kernel is deterministic."""
_KERNEL_STATUS: dict[str, str | None] = {"key": None, "error": None}
"""The build key of the loaded kernel library, or why none could be built or loaded (:func:`kernel_status`)."""


def _cpu_signature() -> str:
    """The CPU model and flags: a ``-march=native`` library is only valid on the same CPU kind."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor()
    wanted = [line for line in lines if line.startswith(("model name", "flags"))][:2]
    return platform.machine() + "\n".join(wanted)


def adadelta_kernel() -> Callable | None:
    """The compiled Adadelta kernel (ctypes function), built once into the cache; None without a C compiler."""
    library = _kernel_library()
    return None if library is None else library.adadelta


def adadelta_rank2_kernel() -> Callable | None:
    """The compiled rank-2 Adadelta kernel (ctypes function); None without a C compiler."""
    library = _kernel_library()
    return None if library is None else library.adadelta_rank2


@functools.lru_cache(maxsize=None)
def _kernel_library() -> ctypes.CDLL | None:
    """The kernels' shared library, built once into ``$PEMJ_CACHE/kernels``; None without a C compiler."""
    compiler = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if compiler is None:
        _KERNEL_STATUS["error"] = "no C compiler (cc or gcc) on PATH"
        return None
    key = hashlib.sha256((ADADELTA_C + " ".join(_CC_FLAGS) + _cpu_signature()).encode()).hexdigest()[:16]
    from pemj.common.cache import cache_dir

    target = cache_dir() / "kernels" / f"adadelta-{key}.so"
    try:
        if not target.is_file():
            target.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
                source = Path(tmp) / "adadelta.c"
                source.write_text(ADADELTA_C)
                built = Path(tmp) / target.name
                subprocess.run([compiler, *_CC_FLAGS, str(source), "-o", str(built)], check=True,
                               capture_output=True, timeout=120)
                os.replace(built, target)
        library = ctypes.CDLL(str(target))
    except (OSError, subprocess.SubprocessError) as error:
        detail = getattr(error, "stderr", b"") or b""
        reason = detail.decode(errors="replace").strip().splitlines()[-1:] if detail else [str(error)]
        _KERNEL_STATUS["error"] = f"the C kernel did not build or load ({type(error).__name__}: {reason[0][:200]})"
        return None
    _KERNEL_STATUS.update(key=key, error=None)
    floats = [ctypes.c_float] * 3
    library.adadelta.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_long] + floats
    library.adadelta.restype = None
    library.adadelta_rank2.argtypes = [ctypes.c_void_p] * 7 + [ctypes.c_long] * 2 + floats
    library.adadelta_rank2.restype = None
    return library


def kernel_status() -> dict[str, str | None]:
    """``{"key", "error"}`` of the kernel library after :func:`adadelta_kernel` was asked for it."""
    return dict(_KERNEL_STATUS)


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
        self._batch_buffers: dict[tuple[str, int, int], torch.Tensor] = {}
        self._transposes: dict[int, torch.Tensor] = {}
        self._flatten()
        self._autograd = config.gradients == "autograd"
        self._fuse_tail = config.inverse_activation == "linear" and len(self._inv_w) >= 2 and not self._autograd
        use_kernel = config.compiled_adadelta and dtype == torch.float32
        self._kernel = adadelta_kernel() if use_kernel else None
        buffers = (self.flat, self.grad, self.acc_grad, self.acc_delta, self._tmp1, self._tmp2)
        bounds = ((0, self.n_forward_params), (self.n_forward_params, self.flat.numel()))
        self._segments = [tuple(b[lo:hi] for b in buffers) for lo, hi in bounds]
        self._kernel_args = [[(*(t.data_ptr() for t in seg[:4]), seg[0].numel())] for seg in self._segments]
        self._flat_address = self.flat.data_ptr()
        rank2 = self._kernel is not None and self._fuse_tail and self.motor_size == RANK2_MOTOR_SIZE
        self._rank2 = adadelta_rank2_kernel() if rank2 else None
        if self._rank2 is not None:
            self._setup_rank2(buffers)
        self._compiled_epoch = config.compiled_epoch and not self._autograd
        if self._compiled_epoch:
            self._layer_tables = (self._layer_table(self.forward), self._layer_table(self.inverse))

    # ----------------------------------------------------------------------------------- layout

    def _flatten(self) -> None:
        """Make every parameter of F and I a view into ``self.flat``; gradients into ``self.grad``."""
        params = list(self.forward.parameters()) + list(self.inverse.parameters())
        sizes = [p.numel() for p in params]
        self.flat = torch.cat([p.detach().reshape(-1) for p in params]).to(self.dtype)
        self.grad = torch.zeros_like(self.flat)
        self.acc_grad = torch.zeros_like(self.flat)
        self.acc_delta = torch.zeros_like(self.flat)
        self._tmp1 = torch.zeros_like(self.flat)
        self._tmp2 = torch.zeros_like(self.flat)
        grads = []
        offset = 0
        for p, n in zip(params, sizes):
            p.requires_grad_(False)
            p.data = self.flat[offset:offset + n].view(p.shape)
            grads.append(self.grad[offset:offset + n].view(p.shape))
            offset += n
        self.n_forward_params = sum(p.numel() for p in self.forward.parameters())
        n_fw = len(list(self.forward.parameters()))
        fw_grads, inv_grads = grads[:n_fw], grads[n_fw:]
        self._fw_grads, self._inv_grads = fw_grads, inv_grads
        self._fw_w = [layer.weight for layer in self.forward.layers]
        self._fw_b = [layer.bias for layer in self.forward.layers]
        self._fw_gw, self._fw_gb = fw_grads[0::2], fw_grads[1::2]
        self._inv_w = [layer.weight for layer in self.inverse.layers]
        self._inv_b = [layer.bias for layer in self.inverse.layers]
        self._inv_gw, self._inv_gb = inv_grads[0::2], inv_grads[1::2]
        self._fw_wt = [w.t() for w in self._fw_w]
        self._inv_wt = [w.t() for w in self._inv_w]

    def _layer_table(self, model: torch.nn.Module) -> np.ndarray:
        """(L, 4) int64 rows ``(weight offset, bias offset, outputs, inputs)`` of ``model``'s dense layers in
        ``self.flat``, for :func:`pemj.learning.epoch.run_epoch`."""
        base, size = self.flat.data_ptr(), self.flat.element_size()
        return np.array([[(layer.weight.data_ptr() - base) // size, (layer.bias.data_ptr() - base) // size,
                          layer.weight.shape[0], layer.weight.shape[1]] for layer in model.layers], np.int64)

    def _setup_rank2(self, buffers: tuple[torch.Tensor, ...]) -> None:
        """Let the rank-2 kernel update I's 320×320 weight W3 from (W4, δᵀh) without forming its gradient.

        I's flat segment splits into [before W3], W3, [after W3]; W3 is stepped first, while W4
        (after it) still holds the values its gradient was computed with.
        """
        w3, w4 = self._inv_w[-2], self._inv_w[-1]
        start = (w3.data_ptr() - self.flat.data_ptr()) // self.flat.element_size()
        stop = start + w3.numel()
        dth = self._buffer("i_dth", self.motor_size, w3.shape[1])
        row = w4.shape[1] * w4.element_size()
        p, _, a, d = (b[start:stop] for b in buffers[:4])
        self._rank2_args = (p.data_ptr(), a.data_ptr(), d.data_ptr(), w4.data_ptr(), w4.data_ptr() + row,
                            dth.data_ptr(), dth.data_ptr() + dth.shape[1] * dth.element_size(),
                            w3.shape[0], w3.shape[1])
        around = ((self.n_forward_params, start), (stop, self.flat.numel()))
        self._kernel_args[1] = [(*(b[lo].data_ptr() for b in buffers[:4]), hi - lo) for lo, hi in around if hi > lo]

    def _buffer(self, name: str, rows: int, cols: int) -> torch.Tensor:
        """A preallocated (rows, cols) work buffer, reused across steps and updates (no slicing:
        a torch slice costs ~2 µs, which matters at ~60 buffer uses per minibatch step)."""
        key = (name, rows, cols)
        buf = self._batch_buffers.get(key)
        if buf is None:
            buf = torch.empty(rows, cols, dtype=self.dtype)
            self._batch_buffers[key] = buf
            self._transposes[id(buf)] = buf.t()
        return buf

    def _t(self, buffer: torch.Tensor) -> torch.Tensor:
        """The cached transposed view of a work buffer (``.t()`` itself costs ~1.7 µs)."""
        return self._transposes[id(buffer)]

    # ----------------------------------------------------------------------------------- draws

    def draw_epoch(self, n: int) -> EpochDraws:
        """Draw the shuffles and dropout masks of one epoch over ``n`` samples (advances the RNG)."""
        rng = self.rng
        forward_order = torch.from_numpy(rng.permutation(n))
        inverse_order = torch.from_numpy(rng.permutation(n))
        rate = self.inverse.dropout_rate
        widths = [self._inv_w[i].shape[0] for i in range(len(self.inverse.dropouts))]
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
        with torch_threads(UPDATE_THREADS):  # the torch path's gathers too: two threads cost 10-60x on a busy CPU
            draws = self.draw_epoch(n)
            return self.update_with(motor_t, codes_t, draws)

    def update_with(self, motor: torch.Tensor, codes: torch.Tensor, draws: EpochDraws) -> dict[str, float]:
        """:meth:`update` with given draws (tensors of this learner's dtype)."""
        if self._compiled_epoch:
            with torch_threads(UPDATE_THREADS):
                return self._compiled_update(motor, codes, draws)
        n = motor.shape[0]
        bs = self.config.batch_size
        fw_x = motor.index_select(0, draws.forward_order).split(bs)
        fw_t = codes.index_select(0, draws.forward_order).split(bs)
        inv_x = codes.index_select(0, draws.inverse_order).split(bs)
        inv_t = motor.index_select(0, draws.inverse_order).split(bs)
        masks = list(zip(*(m.split(bs) for m in draws.masks))) or [[]] * len(fw_x)
        batches = len(fw_x)
        fw_diff = torch.empty(n, self.code_size, dtype=self.dtype)
        inv_diff = torch.empty(n, self.motor_size, dtype=self.dtype)
        fw_diffs, inv_diffs = fw_diff.split(bs), inv_diff.split(bs)
        forward_step = self._forward_step_autograd if self._autograd else self._forward_step
        inverse_step = self._inverse_step_autograd if self._autograd else self._inverse_step
        with torch_threads(UPDATE_THREADS):
            for k in range(batches):
                forward_step(fw_x[k], fw_t[k], fw_diffs[k])
                self._adadelta(0)
                inverse_step(inv_x[k], inv_t[k], masks[k], inv_diffs[k])
                self._adadelta(1)
        return {"forward_loss": float(fw_diff.square().mean()), "inverse_loss": float(inv_diff.square().mean()),
                "batches": batches}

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

    def _autograd_gradients(self, model: torch.nn.Module, loss_of: Callable[[], torch.Tensor]) -> None:
        """Gradients of ``loss_of()`` with respect to ``model``'s parameters, by autograd, into their
        views of ``self.grad`` (``models.gradients: autograd``)."""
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

    def _forward_step_autograd(self, x: torch.Tensor, t: torch.Tensor, diff: torch.Tensor) -> None:
        """:meth:`_forward_step` through autograd and :class:`~pemj.learning.models.ForwardModel`'s own forward."""

        def loss() -> torch.Tensor:
            prediction = self.forward(x)
            diff.copy_(prediction.detach() - t)
            return torch.nn.functional.mse_loss(prediction, t)

        self._autograd_gradients(self.forward, loss)

    def _inverse_step_autograd(self, x: torch.Tensor, t: torch.Tensor, masks: list[torch.Tensor] | tuple,
                               diff: torch.Tensor) -> None:
        """:meth:`_inverse_step` through autograd and :meth:`~pemj.learning.models.InverseModel.forward_with_masks`."""

        def loss() -> torch.Tensor:
            prediction = self.inverse.forward_with_masks(x, list(masks))
            diff.copy_(prediction.detach() - t)
            return torch.nn.functional.mse_loss(prediction, t)

        self._autograd_gradients(self.inverse, loss)

    def _forward_step(self, x: torch.Tensor, t: torch.Tensor, diff: torch.Tensor) -> None:
        """Gradients of F's minibatch MSE into ``self.grad``; prediction − target into ``diff``."""
        rows = x.shape[0]
        ws, wts, bs, gws, gbs = self._fw_w, self._fw_wt, self._fw_b, self._fw_gw, self._fw_gb
        hidden = []
        h = x
        for i in range(len(ws) - 1):
            out = self._buffer(f"f_h{i}", rows, ws[i].shape[0])
            torch.addmm(bs[i], h, wts[i], out=out)
            out.clamp_min_(0.0)
            hidden.append(out)
            h = out
        y = self._buffer("f_y", rows, ws[-1].shape[0])
        torch.addmm(bs[-1], h, wts[-1], out=y)
        y.sigmoid_()
        torch.sub(y, t, out=diff)
        # dL/dz = 2 (y − t) / (rows · dims) · y (1 − y)
        delta = self._buffer("f_d_out", rows, y.shape[1])
        torch.ops.aten.sigmoid_backward.grad_input(diff, y, grad_input=delta)
        delta.mul_(2.0 / (rows * y.shape[1]))
        inputs = [x, *hidden]
        for i in range(len(ws) - 1, -1, -1):
            torch.mm(self._t(delta), inputs[i], out=gws[i])
            torch.sum(delta, 0, out=gbs[i])
            if i == 0:
                break
            back = self._buffer(f"f_d{i - 1}", rows, ws[i].shape[1])
            torch.mm(delta, ws[i], out=back)
            # ReLU': the activation is positive exactly where the pre-activation was
            torch.ops.aten.threshold_backward.grad_input(back, inputs[i], 0.0, grad_input=back)
            delta = back

    def _inverse_step(self, x: torch.Tensor, t: torch.Tensor, masks: list[torch.Tensor],
                      diff: torch.Tensor) -> None:
        """Gradients of I's minibatch MSE into ``self.grad``; prediction − target into ``diff``."""
        rows = x.shape[0]
        ws, wts, bs, gws, gbs = self._inv_w, self._inv_wt, self._inv_b, self._inv_gw, self._inv_gb
        act = self.inverse.hidden_activation
        n_layers = len(ws)
        last_dense = n_layers - 2 if self._fuse_tail else n_layers - 1
        pre, post = [], []  # pre-activation outputs and the (activated, dropped) inputs of each layer
        h = x
        for i in range(last_dense):
            z = self._buffer(f"i_z{i}", rows, ws[i].shape[0])
            torch.addmm(bs[i], h, wts[i], out=z)
            a = self._activate(z, act, f"i_a{i}")
            pre.append(z)
            if i < len(masks):
                dropped = self._buffer(f"i_drop{i}", rows, ws[i].shape[0])
                torch.mul(a, masks[i], out=dropped)
                a = dropped
            post.append(a)
            h = a
        y = self._buffer("i_y", rows, self.motor_size)
        if self._fuse_tail:
            # Linear tail: y = (h W3ᵀ + b3) W4ᵀ + b4 = h (W4 W3)ᵀ + (W4 b3 + b4)
            w3, w4, b3, b4 = ws[-2], ws[-1], bs[-2], bs[-1]
            tail_w = self._buffer("i_tail_w", self.motor_size, w3.shape[1])
            torch.mm(w4, w3, out=tail_w)
            tail_b = self._buffer("i_tail_b", 1, self.motor_size)[0]
            torch.addmv(b4, w4, b3, out=tail_b)
            torch.addmm(tail_b, h, self._t(tail_w), out=y)
        else:
            torch.addmm(bs[-1], h, wts[-1], out=y)
        torch.sub(y, t, out=diff)
        delta = self._buffer("i_d_out", rows, self.motor_size)
        torch.mul(diff, 2.0 / (rows * self.motor_size), out=delta)
        if self._fuse_tail:
            w3, w4, b3 = ws[-2], ws[-1], bs[-2]
            # z3 = h W3ᵀ + b3; gW4 = δᵀ z3 = (δᵀ h) W3ᵀ + (Σδ) b3ᵀ; gb4 = Σδ
            dth = self._buffer("i_dth", self.motor_size, h.shape[1])
            torch.mm(self._t(delta), h, out=dth)
            torch.sum(delta, 0, out=gbs[-1])
            torch.mm(dth, wts[-2], out=gws[-1])
            gws[-1].addr_(gbs[-1], b3)
            # δ3 = δ W4; gW3 = δ3ᵀ h = W4ᵀ (δᵀ h); gb3 = W4ᵀ Σδ; δ into h = δ3 W3 = δ (W4 W3)
            if self._rank2 is None:  # else the rank-2 kernel steps W3 straight from W4 and dth
                torch.mm(wts[-1], dth, out=gws[-2])
            torch.mv(wts[-1], gbs[-1], out=gbs[-2])
            back = self._buffer(f"i_back{last_dense - 1}", rows, h.shape[1])
            torch.mm(delta, self._buffer("i_tail_w", self.motor_size, w3.shape[1]), out=back)
        else:
            back = None
        inputs = [x, *post]
        top = last_dense if self._fuse_tail else n_layers - 1
        if not self._fuse_tail:
            torch.mm(self._t(delta), inputs[top], out=gws[top])
            torch.sum(delta, 0, out=gbs[top])
            back = self._buffer(f"i_back{top - 1}", rows, ws[top].shape[1])
            torch.mm(delta, ws[top], out=back)
        for i in range(top - 1, -1, -1):
            # back = dL/d(post[i]); undo dropout, then the activation, to get dL/d(pre[i])
            if i < len(masks):
                back.mul_(masks[i])
            self._activation_backward(back, pre[i], post[i], act, f"i_ab{i}")
            torch.mm(self._t(back), inputs[i], out=gws[i])
            torch.sum(back, 0, out=gbs[i])
            if i == 0:
                break
            nxt = self._buffer(f"i_back{i - 1}", rows, ws[i].shape[1])
            torch.mm(back, ws[i], out=nxt)
            back = nxt

    def _activate(self, z: torch.Tensor, act: str, name: str) -> torch.Tensor:
        """The hidden activation of ``z``: z itself (linear) or a new buffer."""
        if act == "linear":
            return z
        out = self._buffer(name, z.shape[0], z.shape[1])
        if act == "relu":
            torch.clamp_min(z, 0.0, out=out)
        else:
            torch.tanh(z, out=out)
        return out

    def _activation_backward(self, grad: torch.Tensor, z: torch.Tensor, post: torch.Tensor, act: str,
                             name: str) -> None:
        """In place: grad ← grad · act'(z); ``post`` is unused (tanh' is recomputed from z)."""
        if act == "linear":
            return
        work = self._buffer(name, z.shape[0], z.shape[1])
        if act == "relu":
            torch.gt(z, 0.0, out=work)
            grad.mul_(work)
        else:
            torch.tanh(z, out=work)
            work.mul_(work).neg_().add_(1.0)
            grad.mul_(work)

    def _adadelta(self, segment: int) -> None:
        """Keras-1 Adadelta on segment 0 (F's parameters) or 1 (I's) of the flat buffers.

        Δ = g·sqrt((d+ε)/(a+ε)) (one square root instead of two: equal up to rounding). Uses the
        compiled kernel when one is available (one pass, ~60 µs for F+I), else 10 torch ops (~200-330 µs).
        Each model's step runs right after its gradients, while they are still in cache.
        """
        rho, eps, lr = self.config.rho, self.config.epsilon, self.config.learning_rate
        if self._kernel is not None:
            if self.flat.data_ptr() != self._flat_address:
                raise RuntimeError("the flat parameter buffer was reallocated; the compiled kernel's pointers "
                                   "would write freed memory (OnlineLearner must keep self.flat in place)")
            if segment == 1 and self._rank2 is not None:
                self._rank2(*self._rank2_args, rho, eps, lr)
            for p_ptr, g_ptr, a_ptr, d_ptr, n in self._kernel_args[segment]:
                self._kernel(p_ptr, g_ptr, a_ptr, d_ptr, n, rho, eps, lr)
            return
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
        """Which arithmetic the updates run: ``{"kind": "compiled-epoch", "numba", "cpu"}``
        (``models.compiled_epoch``), ``{"kind": "c-kernel", "build_key", "cpu"}`` or ``{"kind": "torch", "reason",
        "cpu"}``. Runs on different paths (or CPUs: the kernel is built with -march=native, numba compiles for
        the host) agree only up to the last bits, so run.json and the checkpoint record it.
        With ``models.gradients: autograd`` the dict also holds ``"gradients": "autograd"``."""
        extra = {"gradients": "autograd"} if self._autograd else {}
        if self._compiled_epoch:
            return {"kind": "compiled-epoch", "numba": numba_version(), "cpu": _cpu_model()}
        if self._kernel is not None:
            return {"kind": "c-kernel", "build_key": kernel_status()["key"], "cpu": _cpu_model(), **extra}
        reason = ("models.compiled_adadelta is false" if not self.config.compiled_adadelta
                  else "float64 learner" if self.dtype != torch.float32 else kernel_status()["error"])
        return {"kind": "torch", "reason": reason, "cpu": _cpu_model(), **extra}

    @property
    def uses_compiled_kernels(self) -> bool:
        """True when compiled code runs the Adadelta step (the compiled epoch, or the C kernel on the torch-ops
        path); runs with and without it differ in the last bits."""
        return self._compiled_epoch or self._kernel is not None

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
