"""``pemj bench learning``: what the learning stack costs per iteration, on this machine.

Medians over ``--repeats`` repetitions (short operations are timed over an inner loop and
divided): encoding one frame and a batch of 20 (each precision; with the cost per frame), one
online update of F and I on 1,016 samples (the compiled epoch, the autograd reference path, and a plain
autograd + ``torch.optim.Adadelta`` loop for comparison), one
goal-SOM update from a 16-code window, one test-set (200 samples) MSE evaluation, and one CAE
training step (batch 32) per architecture.
The precision check reports the largest code difference from float32 on real frames with the
cached CAE when both exist (else on synthetic frames with an untrained CAE).

Encoding and the CAE training steps run on ``cae.device`` (``--device cuda`` on a GPU machine: the
"40 epochs" estimate of the paper CAE is then the GPU's); the online updates always run on the CPU,
where pemj runs them.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import statistics
import time
from typing import Callable

import numpy as np
import torch

from pemj.learning.cae import (ENCODE_THREADS, PRECISIONS, FrozenEncoder, build_cae, describe_device, frames_to_tensor,
                      resolve_device)
from pemj.common import numerics
from pemj.common.config import Config, GoalsConfig, build_config
from pemj.common.errors import PemjError
from pemj.learning.goals import GoalSOM
from pemj.learning.epoch import numba_version
from pemj.learning.training import UPDATE_THREADS, OnlineLearner, torch_threads

UPDATE_SAMPLES = 1016
"""16 recent samples + a full 1000-slot memory (AC §3.6)."""
TEST_SAMPLES = 200
"""Test-set size (AC §8.1)."""


def _median_seconds(function: Callable[[], object], repeats: int, inner: int = 1) -> tuple[float, float]:
    """(median, minimum) over ``repeats`` of the mean time of ``inner`` calls, after one warm-up call.

    The minimum estimates the cost on an idle machine; on a shared CPU the median can be far above it."""
    function()
    times = []
    for _ in range(max(repeats, 1)):
        began = time.perf_counter()
        for _ in range(inner):
            function()
        times.append((time.perf_counter() - began) / inner)
    return statistics.median(times), min(times)


def _rotated_seconds(functions: list[Callable[[], object]], repeats: int) -> list[tuple[float, float]]:
    """(median, minimum) seconds of each function, timed once per round in turn over ``repeats`` rounds
    (after one warm-up call each), so that each round sees the machine at the same speed."""
    for function in functions:
        function()
    times: list[list[float]] = [[] for _ in functions]
    for _ in range(max(repeats, 1)):
        for function, spent in zip(functions, times):
            began = time.perf_counter()
            function()
            spent.append(time.perf_counter() - began)
    return [(statistics.median(spent), min(spent)) for spent in times]


def _naive_update(learner: OnlineLearner) -> Callable[[np.ndarray, np.ndarray], None]:
    """A plain torch loop (autograd, torch.optim.Adadelta, minibatch 16) over copies of F and I."""
    import copy

    forward, inverse = copy.deepcopy(learner.forward), copy.deepcopy(learner.inverse)
    for p in (*forward.parameters(), *inverse.parameters()):
        p.data = p.data.clone()
        p.requires_grad_(True)
    cfg = learner.config
    opt_f = torch.optim.Adadelta(forward.parameters(), lr=cfg.learning_rate, rho=cfg.rho, eps=cfg.epsilon)
    opt_i = torch.optim.Adadelta(inverse.parameters(), lr=cfg.learning_rate, rho=cfg.rho, eps=cfg.epsilon)
    inverse.train()

    def update(motor: np.ndarray, codes: np.ndarray) -> None:
        m, c = torch.as_tensor(motor, dtype=torch.float32), torch.as_tensor(codes)
        for model, opt, x, y in ((forward, opt_f, m, c), (inverse, opt_i, c, m)):
            order = torch.randperm(len(x))
            for s in range(0, len(x), cfg.batch_size):
                idx = order[s:s + cfg.batch_size]
                opt.zero_grad()
                torch.nn.functional.mse_loss(model(x[idx]), y[idx]).backward()
                opt.step()

    return update


def _real_frames_and_cae(config: Config):
    """(test frames, trained CAE) from the caches when both exist, else (None, None); never trains."""
    try:
        from pemj.learning.cae import cae_cache_path, load_cae
        from pemj.world.dataset import load_dataset
        from pemj.world.sources import resolve_world

        world = resolve_world(config)
        if not (world.scanned and world.scan_cached):
            return None, None
        dataset = load_dataset(world.dataset_path)
        weights = cae_cache_path(config, dataset)
        if not weights.is_file():
            return None, None
        return dataset.frames[dataset.test_indices], load_cae(weights)[0]
    except Exception:  # a benchmark must not fail on a missing or stale cache
        return None, None


NUMERICS_ROUNDS = 3
"""Child processes per numerics mode with ``--numerics both``, run in turn (portable, native, portable…)."""


def _rows_in_child(mode: str, args: argparse.Namespace) -> list[list[str]]:
    """The benchmark's rows measured in a child process whose numerics are ``mode`` (``portable``/``native``)."""
    import json
    import os
    import subprocess
    import sys

    command = [sys.executable, "-m", "pemj", "bench", "learning", "--repeats", str(getattr(args, "repeats", 5)),
               "--json", *(["--quick"] if getattr(args, "quick", False) else [])]
    for path in getattr(args, "config", []) or []:
        command += ["--config", str(path)]
    for assignment in getattr(args, "sets", []) or []:
        command += ["--set", assignment]
    env = {name: value for name, value in os.environ.items() if name not in numerics.PORTABLE_ENVIRONMENT}
    env[numerics.MODE_VARIABLE] = mode
    done = subprocess.run(command, capture_output=True, text=True, env=env)
    if done.returncode != 0:
        raise PemjError(f"the {mode} benchmark process failed: {(done.stderr.strip().splitlines() or ['?'])[-1]}")
    return json.loads(done.stdout.strip().splitlines()[-1])["rows"]


def _compare_numerics(args: argparse.Namespace) -> int:
    """Print each row's median under the portable and the native numerics, children run in turn."""
    seconds: dict[str, dict[str, list[float]]] = {}
    for _ in range(NUMERICS_ROUNDS):
        for mode in ("portable", "native"):
            for name, median, _best, _note in _rows_in_child(mode, args):
                seconds.setdefault(name, {}).setdefault(mode, []).append(float(median.split()[0]))
    print(f"pemj bench learning --numerics both — {numerics.cpu_info()['model']}: medians of "
          f"{NUMERICS_ROUNDS} child processes per mode, run in turn, each the median of "
          f"{getattr(args, 'repeats', 5)} repeats; portable = pinned kernels (pemj.common.numerics), "
          "native = this CPU's own")
    width = max(len(name) for name in seconds)
    print(f"{'':<{width}}  {'portable':>11}  {'native':>11}  portable / native")
    for name, modes in seconds.items():
        pinned, native = statistics.median(modes["portable"]), statistics.median(modes["native"])
        print(f"{name:<{width}}  {pinned:>8.2f} ms  {native:>8.2f} ms  {pinned / native:.2f}")
    return 0


def main(args: argparse.Namespace) -> int:
    """Print the benchmark table (or, with ``--numerics both``, the portable against the native one); returns 0."""
    if getattr(args, "numerics", "this") == "both":
        return _compare_numerics(args)
    repeats = int(getattr(args, "repeats", 5))
    config = build_config(getattr(args, "config", []) or [], getattr(args, "sets", []) or [])
    device = resolve_device(config.cae.device)
    rng = np.random.default_rng(0)
    rows: list[tuple[str, str, str, str]] = []

    def add(name: str, seconds: tuple[float, float], note: str = "") -> None:
        rows.append((name, f"{seconds[0] * 1e3:.2f} ms", f"{seconds[1] * 1e3:.2f} ms", note))

    # --- encoding
    frames = rng.integers(0, 256, (200, 64, 64), dtype=np.uint8)
    real_frames, trained = _real_frames_and_cae(config)
    check_frames = real_frames if real_frames is not None else frames
    source = "trained CAE, real test frames" if trained is not None else "untrained CAE, synthetic frames"
    reference_codes = None
    quick = getattr(args, "quick", False)
    for architecture in ("light",) if quick else ("light", "paper"):
        for precision in PRECISIONS:
            if trained is not None and architecture == trained.architecture:
                model = build_cae(architecture)
                model.load_state_dict(trained.state_dict())
            else:
                model = build_cae(architecture)
            encoder = FrozenEncoder(model, precision, device=device)
            inner = 20 if architecture == "light" else 2
            one = _median_seconds(lambda: encoder.encode(frames[:1]), repeats, inner)
            twenty = _median_seconds(lambda: encoder.encode(frames[:20]), repeats, max(inner // 4, 1))
            note = f"{twenty[0] / 20 * 1e3:.3f} ms per frame"
            if architecture == config.cae.architecture:
                codes = encoder.encode(check_frames)
                if precision == "float32":
                    reference_codes = codes
                else:
                    note += f"; max |code − float32| = {np.abs(codes - reference_codes).max():.1e} ({source})"
            add(f"encode 1 frame, {architecture}, {precision}", one)
            add(f"encode 20 frames, {architecture}, {precision}", twenty, note)

    # --- online update of F and I: the paths timed in rotation, so that a drift of the machine's speed (a
    # shared CPU) moves them all alike and the ratios hold
    motor, codes = rng.random((UPDATE_SAMPLES, 2)), rng.random((UPDATE_SAMPLES, 32)).astype(np.float32)
    fast = OnlineLearner(dataclasses.replace(config.models, gradients="hand"), seed=0)
    reference = OnlineLearner(dataclasses.replace(config.models, gradients="autograd"), seed=0)
    naive = _naive_update(fast)

    def naive_update() -> None:
        with torch_threads(UPDATE_THREADS):
            naive(motor, codes)

    paths = [lambda: fast.update(motor, codes), lambda: reference.update(motor, codes), naive_update]
    fast_seconds, reference_seconds, naive_seconds = _rotated_seconds(paths, repeats)
    add(f"update F+I, {UPDATE_SAMPLES} samples, compiled epoch", fast_seconds,
        f"one numba call per epoch (models.gradients: hand, numba {numba_version()})")
    add(f"update F+I, {UPDATE_SAMPLES} samples, autograd path", reference_seconds,
        f"models.gradients: autograd, the reference; {UPDATE_THREADS} torch thread(s)")
    add(f"update F+I, {UPDATE_SAMPLES} samples, naive autograd loop", naive_seconds,
        f"torch.optim.Adadelta, {UPDATE_THREADS} torch thread(s), for comparison; compiled epoch "
        f"{naive_seconds[0] / fast_seconds[0]:.1f}x faster (medians, timed in rotation)")

    # --- goal SOM, evaluation
    som = GoalSOM(GoalsConfig(), 32, 0)
    window = rng.random((16, 32))
    add("goal SOM update, 16 codes", _median_seconds(lambda: som.update(window), repeats, 20))
    test_motor, test_codes = rng.random((TEST_SAMPLES, 2)), rng.random((TEST_SAMPLES, 32)).astype(np.float32)
    add(f"test-set MSE evaluation, {TEST_SAMPLES} samples",
        _median_seconds(lambda: fast.evaluate(test_motor, test_codes), repeats, 20))

    # --- CAE training steps
    batch = frames_to_tensor(frames[:32]).to(device)
    for architecture, steps in () if quick else (("light", repeats), ("paper", 1 if device.type == "cpu" else repeats)):
        model = build_cae(architecture).to(device).train()
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)

        def step() -> None:
            loss = torch.nn.functional.mse_loss(model(batch), batch)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            if device.type == "cuda":
                torch.cuda.synchronize(device)

        with torch_threads(config.cae.train_threads or torch.get_num_threads()):
            seconds = _median_seconds(step, steps)
        epochs_40 = seconds[0] * 774 * 40 / 60
        add(f"CAE train step, batch 32, {architecture}", seconds,
            f"≈ {epochs_40:.0f} min for 40 epochs of 24,764 frames; {config.cae.train_threads or 'default'} thread(s)")

    if getattr(args, "json", False):
        import json

        print(json.dumps({"numerics": "portable" if numerics.portable() else "native", "rows": rows}))
        return 0
    print(f"pemj bench learning — {platform.processor() or platform.machine()}, torch {torch.__version__}, "
          f"{torch.get_num_threads()} torch threads by default (encode: {ENCODE_THREADS}, update: {UPDATE_THREADS}, "
          f"CAE training: {config.cae.train_threads or 'default'}), medians of {repeats}; CAE encoding and "
          f"training on {describe_device(device)}, online updates on the CPU; numerics "
          f"{'portable' if numerics.portable() else 'native'} (pemj.common.numerics)")
    width = max(len(r[0]) for r in rows)
    print(f"{'':<{width}}  {'median':>11}  {'min':>11}")
    for name, median, best, note in rows:
        print(f"{name:<{width}}  {median:>11}  {best:>11}  {note}")
    return 0
