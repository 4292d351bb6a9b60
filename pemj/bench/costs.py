"""``pemj bench costs``: how an iteration's cost grows with the memory size and the movement amplitude.

Two tables, in Markdown, for the configured world and update path:

* **memory size** (:data:`MEMORY_SIZES` slots, full): the online epoch over the recent window plus the
  memory (``models.recent_samples`` + M samples), timed alone with the configured update path and, for
  comparison, the autograd reference path (``models.gradients: autograd``); the rest of an iteration does not
  depend on M;
* **movement amplitude** (:data:`AMPLITUDES_MM`): moves of that length in random directions across the
  travel, and what the loop does with each: the samples recorded along the move, the frames it renders
  (the recent window's samples plus those the memory takes, drawn at ``memory.offer_probability``), and
  the median time of the physics, of rendering those frames and of encoding them.

Medians over ``--repeats``; the rows are measured, nothing is extrapolated.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import statistics
import time
from typing import Callable

import numpy as np

from pemj.common.config import build_config

MEMORY_SIZES = (100, 500, 1000, 2000)
"""Memory sizes of the table (slots; the paper's is 1000, AC §4)."""
AMPLITUDES_MM = (25, 50, 100, 200, 400)
"""Move lengths of the table, mm (the travel is 750 mm across; exp4's moves have a median of ~100 mm)."""
MOVES_PER_AMPLITUDE = 12
"""Moves timed per amplitude and repeat."""


def _median_ms(function: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``function`` over ``repeats`` calls after one warm-up, ms."""
    function()
    times = []
    for _ in range(max(repeats, 1)):
        began = time.perf_counter()
        function()
        times.append(time.perf_counter() - began)
    return statistics.median(times) * 1e3


def memory_rows(config, repeats: int) -> list[tuple[int, int, float, float]]:
    """(memory size, training samples, update ms on the configured path, update ms on the autograd path)."""
    from pemj.learning.training import OnlineLearner

    rng = np.random.default_rng(0)
    autograd = dataclasses.replace(config.models, gradients="autograd")
    rows = []
    for size in MEMORY_SIZES:
        n = config.models.recent_samples + size
        motor, codes = rng.random((n, 2)), rng.random((n, 32)).astype(np.float32)
        configured = OnlineLearner(config.models, seed=0)
        reference = OnlineLearner(autograd, seed=0)
        rows.append((size, n, _median_ms(lambda: configured.update(motor, codes), repeats),
                     _median_ms(lambda: reference.update(motor, codes), repeats)))
    return rows


def _targets(amplitude_mm: float, count: int, range_mm: float, rng: np.random.Generator) -> list[np.ndarray]:
    """``count`` move targets (mm) ``amplitude_mm`` away from the previous one, inside the travel."""
    position = np.full(2, range_mm / 2.0)
    targets = []
    for _ in range(count):
        for _attempt in range(100):
            angle = rng.uniform(0.0, 2.0 * np.pi)
            target = position + amplitude_mm * np.array([np.cos(angle), np.sin(angle)])
            if np.all((target >= 0.0) & (target <= range_mm)):
                break
        targets.append(target)
        position = target
    return targets


def amplitude_rows(config, inputs, repeats: int) -> list[tuple]:
    """(amplitude mm, samples per move, frames rendered, physics ms, rendering ms, encoding ms) per amplitude."""
    from pemj.experiment.loop import build_world

    world = build_world(config, inputs.dataset)
    range_mm = config.sim.motor_range_mm
    recent = config.models.recent_samples
    offer = config.memory.offer_probability
    rows = []
    try:
        for amplitude in AMPLITUDES_MM:
            rng = np.random.default_rng(amplitude)
            samples, frames_rendered, physics, rendering, encoding = [], [], [], [], []
            for _ in range(max(repeats, 1)):
                targets = _targets(amplitude, MOVES_PER_AMPLITUDE, range_mm, rng)
                world.reset(np.full(2, range_mm / 2.0))
                for target in targets:
                    began = time.perf_counter()
                    move = world.move(np.asarray(target) / range_mm)
                    moved = time.perf_counter()
                    n = len(move.positions)
                    taken = {int(i) for i in np.flatnonzero(rng.random(n) < offer)}
                    used = sorted(set(range(max(0, n - recent), n)) | taken)
                    frames = world.render_states(move, used)
                    rendered = time.perf_counter()
                    inputs.encoder.encode(frames)
                    encoded = time.perf_counter()
                    samples.append(n)
                    frames_rendered.append(len(used))
                    physics.append(moved - began)
                    rendering.append(rendered - moved)
                    encoding.append(encoded - rendered)
            rows.append((amplitude, statistics.mean(samples), statistics.mean(frames_rendered),
                         statistics.median(physics) * 1e3, statistics.median(rendering) * 1e3,
                         statistics.median(encoding) * 1e3))
    finally:
        world.close()
    return rows


def main(args: argparse.Namespace) -> int:
    """Print both tables; returns 0."""
    from pemj.world.gl import ensure_backend

    backend = ensure_backend(required=False)
    from pemj.experiment.loop import needs_gl
    from pemj.experiment.preparation import resolve
    from pemj.cli.progress import prepare_with_progress

    config = build_config(args.config, list(args.sets))
    resolved = resolve(config)
    if config.sim.world == "gantry":
        from pemj.world.sim import require_gantry

        require_gantry(config.sim, "pemj bench costs")
    if needs_gl(config):
        backend = ensure_backend()
    inputs = prepare_with_progress(resolved, "pemj: bench: preparing")
    repeats = int(args.repeats)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, GL {backend or 'none'}; "
          f"world: {config.sim.world}; config: {' '.join(args.config) or 'defaults'}; medians of {repeats}")
    print()
    print(f"| memory size | training samples | online epoch, ms (gradients: {config.models.gradients}) "
          "| online epoch, ms (autograd) |")
    print("|---|---|---|---|")
    for size, n, configured, reference in memory_rows(config, repeats):
        print(f"| {size} | {n} | {configured:.1f} | {reference:.1f} |")
    print()
    print("| amplitude, mm | samples per move | frames rendered | physics, ms | rendering, ms | encoding, ms |")
    print("|---|---|---|---|---|---|")
    for amplitude, samples, frames, physics, rendering, encoding in amplitude_rows(config, inputs, repeats):
        print(f"| {amplitude} | {samples:.1f} | {frames:.1f} | {physics:.2f} | {rendering:.2f} | {encoding:.2f} |")
    return 0
